//! Schema-driven decoding of message payloads: OMG CDR (XCDR1, little and
//! big endian, as ROS 2 writes it) and the ROS 1 wire format. Pure.
//!
//! A [`Decoder`] is built once per channel from its [`Schema`] and the set
//! of fields some reader needs ([`Need`]); each payload is then walked in
//! wire order, decoding the needed fields into a [`Value`] and skipping the
//! others (a skipped primitive array costs one length read). CDR aligns
//! each primitive to its size (at most 8) counted from the byte after the
//! 4-byte encapsulation header; ROS 1 has no header, no alignment, strings
//! without a terminator and `time`/`duration` as two 32-bit integers.

use super::schema::{Arity, Elem, Prim, Schema};

/// The wire format of a channel.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Wire {
    /// CDR with its encapsulation header (ROS 2).
    Cdr,
    /// ROS 1 serialisation.
    Ros1,
}

impl Wire {
    /// The definition dialect of recordings on this wire.
    pub fn dialect(self) -> super::schema::Dialect {
        match self {
            Self::Cdr => super::schema::Dialect::Ros2,
            Self::Ros1 => super::schema::Dialect::Ros1,
        }
    }
}

/// A decoded value; a field nobody needed is [`Value::Skipped`].
#[derive(Debug, Clone, PartialEq, Default)]
pub enum Value {
    /// Not decoded.
    #[default]
    Skipped,
    /// `bool`.
    Bool(bool),
    /// Signed integers.
    Int(i64),
    /// Unsigned integers.
    UInt(u64),
    /// Floats (float32 widened exactly).
    Float(f64),
    /// Strings.
    Str(String),
    /// ROS 1 `time` / `duration`, nanoseconds.
    Nanos(i64),
    /// Arrays and sequences.
    Array(Vec<Value>),
    /// A message: one value per field, in the type's field order.
    Msg(Vec<Value>),
}

impl Value {
    /// The value as a float, if numeric.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Self::Int(v) => Some(v as f64),
            Self::UInt(v) => Some(v as f64),
            Self::Float(v) => Some(v),
            _ => None,
        }
    }
}

/// A payload that does not decode as its schema says.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("at byte {offset}, field {field}: {reason}")]
pub struct DecodeError {
    /// Offset in the payload, bytes.
    pub offset: usize,
    /// The field, as a path from the message (`markers[3].pose.position.x`).
    pub field: String,
    /// What is wrong.
    pub reason: String,
}

impl DecodeError {
    fn within(mut self, name: &str) -> Self {
        self.field = if self.field.is_empty() {
            name.to_string()
        } else if self.field.starts_with('[') {
            format!("{name}{}", self.field)
        } else {
            format!("{name}.{}", self.field)
        };
        self
    }
}

/// Which fields of each type to decode: `need[type][field]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Need(pub Vec<Vec<bool>>);

impl Need {
    /// Nothing.
    pub fn none(s: &Schema) -> Self {
        Self(
            s.types
                .iter()
                .map(|t| vec![false; t.fields.len()])
                .collect(),
        )
    }

    /// Every field of every type.
    pub fn all(s: &Schema) -> Self {
        Self(s.types.iter().map(|t| vec![true; t.fields.len()]).collect())
    }

    /// Marks `field` of `ty`.
    pub fn mark(&mut self, ty: usize, field: usize) {
        self.0[ty][field] = true;
    }

    /// Marks every field of `ty` and of the types it contains.
    pub fn mark_all(&mut self, s: &Schema, ty: usize) {
        for (i, f) in s.types[ty].fields.iter().enumerate() {
            self.0[ty][i] = true;
            if let Elem::Msg(m) = f.elem {
                self.mark_all(s, m);
            }
        }
    }
}

/// Decodes the payloads of one channel.
#[derive(Debug, Clone)]
pub struct Decoder {
    schema: Schema,
    need: Need,
    wire: Wire,
    max_array: usize,
}

struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    /// Offset of `buf` in the payload (the CDR header), for error offsets.
    base: usize,
    le: bool,
    align: bool,
}

fn short(c: &Cursor<'_>, need: usize) -> DecodeError {
    DecodeError {
        offset: c.base + c.pos,
        field: String::new(),
        reason: format!(
            "the payload ends (need {need} more bytes, {} left)",
            c.buf.len().saturating_sub(c.pos)
        ),
    }
}

impl<'a> Cursor<'a> {
    fn align_to(&mut self, n: usize) -> Result<(), DecodeError> {
        if self.align && n > 1 {
            let pad = (n - self.pos % n) % n;
            if self.pos + pad > self.buf.len() {
                return Err(short(self, pad));
            }
            self.pos += pad;
        }
        Ok(())
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let end = self.pos.checked_add(n).filter(|e| *e <= self.buf.len());
        let Some(end) = end else {
            return Err(short(self, n));
        };
        let b = &self.buf[self.pos..end];
        self.pos = end;
        Ok(b)
    }

    fn bytes<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        self.align_to(N)?;
        let b = self.take(N)?;
        let mut a = [0u8; N];
        a.copy_from_slice(b);
        if !self.le {
            a.reverse();
        }
        Ok(a)
    }

    fn u32(&mut self) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.bytes::<4>()?))
    }

    fn left(&self) -> usize {
        self.buf.len() - self.pos
    }
}

impl Decoder {
    /// A decoder of `schema` payloads on `wire`, decoding the fields of
    /// `need`; an array longer than `max_array` elements is an error.
    pub fn new(schema: Schema, need: Need, wire: Wire, max_array: usize) -> Self {
        Self {
            schema,
            need,
            wire,
            max_array,
        }
    }

    /// The schema.
    pub fn schema(&self) -> &Schema {
        &self.schema
    }

    /// Decodes one payload: the root message with its needed fields.
    pub fn decode(&self, payload: &[u8]) -> Result<Value, DecodeError> {
        let mut v = Value::Skipped;
        self.decode_into(payload, &mut v)?;
        Ok(v)
    }

    /// [`Decoder::decode`] into `out`, reusing the vectors and strings of
    /// the value already there: a channel whose messages keep their shape
    /// (the same array lengths, strings no longer than before) decodes
    /// without allocating. On an error `out` holds a partial value.
    pub fn decode_into(&self, payload: &[u8], out: &mut Value) -> Result<(), DecodeError> {
        let mut c = match self.wire {
            Wire::Ros1 => Cursor {
                buf: payload,
                pos: 0,
                base: 0,
                le: true,
                align: false,
            },
            Wire::Cdr => {
                if payload.len() < 4 {
                    return Err(DecodeError {
                        offset: 0,
                        field: String::new(),
                        reason: "shorter than the 4-byte CDR encapsulation header".into(),
                    });
                }
                let le = match u16::from_be_bytes([payload[0], payload[1]]) {
                    0x0000 => false,
                    0x0001 => true,
                    id => {
                        return Err(DecodeError {
                            offset: 0,
                            field: String::new(),
                            reason: format!(
                                "encapsulation {id:#06x} is not plain CDR (XCDR1); PL_CDR and XCDR2 are not supported"
                            ),
                        })
                    }
                };
                Cursor {
                    buf: &payload[4..],
                    pos: 0,
                    base: 4,
                    le,
                    align: true,
                }
            }
        };
        self.message(&mut c, Schema::ROOT, true, out)
    }

    /// Decodes a message of type `ty` into `slot` (kept) or past it.
    fn message(
        &self,
        c: &mut Cursor<'_>,
        ty: usize,
        keep: bool,
        slot: &mut Value,
    ) -> Result<(), DecodeError> {
        let def = &self.schema.types[ty];
        // ROS 2 gives an empty type one `uint8` member that its definition
        // text does not list (rosidl's structure_needs_at_least_one_member).
        if def.fields.is_empty() && self.wire == Wire::Cdr {
            c.take(1)?;
        }
        if !keep {
            let mut skipped = Value::Skipped;
            for f in &def.fields {
                self.field(c, f.elem, f.arity, false, &mut skipped)
                    .map_err(|e| e.within(&f.name))?;
            }
            *slot = Value::Skipped;
            return Ok(());
        }
        let mut out = match std::mem::take(slot) {
            Value::Msg(v) => v,
            _ => Vec::with_capacity(def.fields.len()),
        };
        out.resize_with(def.fields.len(), Value::default);
        for ((i, f), v) in def.fields.iter().enumerate().zip(out.iter_mut()) {
            let want = self.need.0[ty][i];
            self.field(c, f.elem, f.arity, want, v)
                .map_err(|e| e.within(&f.name))?;
        }
        *slot = Value::Msg(out);
        Ok(())
    }

    fn field(
        &self,
        c: &mut Cursor<'_>,
        elem: Elem,
        arity: Arity,
        keep: bool,
        slot: &mut Value,
    ) -> Result<(), DecodeError> {
        let n = match arity {
            Arity::One => return self.element(c, elem, keep, slot),
            Arity::Fixed(n) => n,
            Arity::Seq(bound) => {
                let at = c.base + c.pos;
                let n = c.u32()? as usize;
                let err = |reason: String| DecodeError {
                    offset: at,
                    field: String::new(),
                    reason,
                };
                if bound.is_some_and(|b| n > b) {
                    return Err(err(format!(
                        "sequence of {n} elements exceeds its bound {}",
                        bound.unwrap_or(0)
                    )));
                }
                // The limit guards what is decoded; a skipped primitive
                // sequence is bounded by the bytes left (checked below).
                if n > self.max_array && (keep || matches!(elem, Elem::Msg(_))) {
                    return Err(err(format!(
                        "sequence of {n} elements exceeds the limit of {}",
                        self.max_array
                    )));
                }
                // Every element takes at least one byte, except empty messages.
                let min = match elem {
                    Elem::Prim(p) => p.size().unwrap_or(4),
                    Elem::Msg(_) => 0,
                };
                if min > 0 && n.saturating_mul(min) > c.left() {
                    return Err(err(format!(
                        "sequence of {n} elements does not fit in the {} bytes left",
                        c.left()
                    )));
                }
                n
            }
        };
        if n > self.max_array && (keep || matches!(elem, Elem::Msg(_))) {
            return Err(DecodeError {
                offset: c.base + c.pos,
                field: String::new(),
                reason: format!("array of {n} exceeds the limit of {}", self.max_array),
            });
        }
        // Skipping an array of fixed-size primitives is one jump.
        if let (false, Elem::Prim(p)) = (keep, elem) {
            if let Some(size) = p.size().filter(|_| p != Prim::Time && p != Prim::Duration) {
                if n > 0 {
                    c.align_to(size.min(8))?;
                    c.take(n * size)?;
                }
                *slot = Value::Skipped;
                return Ok(());
            }
        }
        if !keep {
            let mut skipped = Value::Skipped;
            for i in 0..n {
                self.element(c, elem, false, &mut skipped)
                    .map_err(|e| e.within(&format!("[{i}]")))?;
            }
            *slot = Value::Skipped;
            return Ok(());
        }
        let mut v = match std::mem::take(slot) {
            Value::Array(v) => v,
            _ => Vec::with_capacity(n),
        };
        v.resize_with(n, Value::default);
        for (i, e) in v.iter_mut().enumerate() {
            self.element(c, elem, true, e)
                .map_err(|e| e.within(&format!("[{i}]")))?;
        }
        *slot = Value::Array(v);
        Ok(())
    }

    fn element(
        &self,
        c: &mut Cursor<'_>,
        elem: Elem,
        keep: bool,
        slot: &mut Value,
    ) -> Result<(), DecodeError> {
        match elem {
            Elem::Msg(t) => self.message(c, t, keep, slot),
            Elem::Prim(p) => prim(c, p, self.wire, keep, slot),
        }
    }
}

/// Decodes a primitive into `slot` (a string reuses the one there).
fn prim(
    c: &mut Cursor<'_>,
    p: Prim,
    wire: Wire,
    keep: bool,
    slot: &mut Value,
) -> Result<(), DecodeError> {
    let v = match p {
        Prim::Bool => Value::Bool(c.bytes::<1>()?[0] != 0),
        Prim::I8 => Value::Int(c.bytes::<1>()?[0] as i8 as i64),
        Prim::U8 => Value::UInt(c.bytes::<1>()?[0] as u64),
        Prim::I16 => Value::Int(i16::from_le_bytes(c.bytes::<2>()?) as i64),
        Prim::U16 => Value::UInt(u16::from_le_bytes(c.bytes::<2>()?) as u64),
        Prim::I32 => Value::Int(i32::from_le_bytes(c.bytes::<4>()?) as i64),
        Prim::U32 => Value::UInt(u32::from_le_bytes(c.bytes::<4>()?) as u64),
        Prim::I64 => Value::Int(i64::from_le_bytes(c.bytes::<8>()?)),
        Prim::U64 => Value::UInt(u64::from_le_bytes(c.bytes::<8>()?)),
        Prim::F32 => Value::Float(f32::from_le_bytes(c.bytes::<4>()?) as f64),
        Prim::F64 => Value::Float(f64::from_le_bytes(c.bytes::<8>()?)),
        Prim::Time => {
            let (s, n) = (c.u32()?, c.u32()?);
            Value::Nanos(s as i64 * 1_000_000_000 + n as i64)
        }
        Prim::Duration => {
            let s = i32::from_le_bytes(c.bytes::<4>()?);
            let n = i32::from_le_bytes(c.bytes::<4>()?);
            Value::Nanos(s as i64 * 1_000_000_000 + n as i64)
        }
        Prim::WString => {
            return Err(DecodeError {
                offset: c.base + c.pos,
                field: String::new(),
                reason: "wstring fields are not supported".into(),
            })
        }
        Prim::String => {
            let at = c.base + c.pos;
            let n = c.u32()? as usize;
            if n > c.left() {
                return Err(DecodeError {
                    offset: at,
                    field: String::new(),
                    reason: format!("string of {n} bytes exceeds the {} left", c.left()),
                });
            }
            let raw = c.take(n)?;
            if !keep {
                *slot = Value::Skipped;
                return Ok(());
            }
            // CDR strings end with a NUL that the length counts; ROS 1's do not.
            let body = match wire {
                Wire::Cdr => match raw.split_last() {
                    Some((0, b)) => b,
                    Some(_) => {
                        return Err(DecodeError {
                            offset: at,
                            field: String::new(),
                            reason: "string without its NUL terminator".into(),
                        })
                    }
                    None => raw,
                },
                Wire::Ros1 => raw,
            };
            let text = String::from_utf8_lossy(body);
            match slot {
                Value::Str(s) => {
                    s.clear();
                    s.push_str(&text);
                }
                other => *other = Value::Str(text.into_owned()),
            }
            return Ok(());
        }
    };
    *slot = if keep { v } else { Value::Skipped };
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::cdr;

    fn point_stamped() -> Schema {
        Schema::parse("geometry_msgs/msg/PointStamped", cdr::schema::POINT_STAMPED).expect("schema")
    }

    /// The dynamic decoder agrees with the hand-written PointStamped decoder.
    #[test]
    fn agrees_with_the_point_stamped_fast_path() {
        let m = cdr::PointStamped {
            header: cdr::Header {
                sec: 1_700_000_000,
                nanosec: 7,
                frame_id: "cell".into(),
            },
            point: [1.5, -2.25, 0.125],
        };
        let b = cdr::encode_point_stamped(&m);
        let s = point_stamped();
        let d = Decoder::new(s.clone(), Need::all(&s), Wire::Cdr, 1000);
        let v = d.decode(&b).expect("decodes");
        let Value::Msg(f) = v else { panic!() };
        let Value::Msg(h) = &f[0] else { panic!() };
        assert_eq!(h[1], Value::Str("cell".into()));
        assert_eq!(
            h[0],
            Value::Msg(vec![Value::Int(1_700_000_000), Value::UInt(7)])
        );
        assert_eq!(
            f[1],
            Value::Msg(vec![
                Value::Float(1.5),
                Value::Float(-2.25),
                Value::Float(0.125)
            ])
        );
        // Only the point: the header is skipped.
        let mut need = Need::none(&s);
        need.mark(Schema::ROOT, 1);
        let Elem::Msg(p) = s.root().fields[1].elem else {
            panic!()
        };
        need.mark_all(&s, p);
        let v = Decoder::new(s, need, Wire::Cdr, 1000)
            .decode(&b)
            .expect("ok");
        let Value::Msg(f) = v else { panic!() };
        assert_eq!(f[0], Value::Skipped);
        assert!(matches!(&f[1], Value::Msg(p) if p[0] == Value::Float(1.5)));
    }

    /// Arrays, sequences, strings and alignment after odd-sized fields, in
    /// both byte orders, against bytes laid out by hand.
    #[test]
    fn sequences_strings_and_alignment_by_hand() {
        let s = Schema::parse(
            "p/T",
            "uint8 a\nfloat64[] b\nstring c\nint16[2] d\nbool e\nint64 f\n",
        )
        .expect("schema");
        for le in [true, false] {
            let mut w: Vec<u8> = vec![0, u8::from(le), 0, 0];
            let put = |w: &mut Vec<u8>, b: &[u8]| {
                let mut b = b.to_vec();
                if !le {
                    b.reverse();
                }
                w.extend_from_slice(&b);
            };
            let pad = |w: &mut Vec<u8>, n: usize| {
                while !(w.len() - 4).is_multiple_of(n) {
                    w.push(0xAA);
                }
            };
            w.push(9); // a
            pad(&mut w, 4);
            put(&mut w, &2u32.to_le_bytes());
            pad(&mut w, 8);
            put(&mut w, &1.5f64.to_le_bytes());
            put(&mut w, &(-3.0f64).to_le_bytes());
            put(&mut w, &4u32.to_le_bytes()); // "abc\0"
            w.extend_from_slice(b"abc\0");
            put(&mut w, &(-2i16).to_le_bytes());
            put(&mut w, &5i16.to_le_bytes());
            w.push(1); // e
            pad(&mut w, 8);
            put(&mut w, &(-7i64).to_le_bytes());
            let d = Decoder::new(s.clone(), Need::all(&s), Wire::Cdr, 10);
            let v = d.decode(&w).unwrap_or_else(|e| panic!("le={le}: {e}"));
            assert_eq!(
                v,
                Value::Msg(vec![
                    Value::UInt(9),
                    Value::Array(vec![Value::Float(1.5), Value::Float(-3.0)]),
                    Value::Str("abc".into()),
                    Value::Array(vec![Value::Int(-2), Value::Int(5)]),
                    Value::Bool(true),
                    Value::Int(-7),
                ]),
                "le={le}"
            );
            // Skipping everything still walks the same bytes to the end.
            let none = Decoder::new(s.clone(), Need::none(&s), Wire::Cdr, 10);
            none.decode(&w).expect("skips");
            // Truncated anywhere: an error naming a field, never a panic.
            for cut in 4..w.len() {
                let e = d.decode(&w[..cut]).expect_err("short");
                assert!(!e.field.is_empty(), "cut {cut}: {e}");
            }
        }
    }

    /// An empty ROS 2 type takes one byte on the wire; a long primitive
    /// sequence nobody reads is skipped whatever the array limit.
    #[test]
    fn empty_types_and_skipped_long_sequences() {
        let s = Schema::parse(
            "p/T",
            "std_msgs/Empty e\nuint8[] data\nfloat64 x\n===\nMSG: std_msgs/Empty\n",
        )
        .expect("schema");
        let mut w = vec![0u8, 1, 0, 0, 0, 0, 0, 0];
        w.extend_from_slice(&1000u32.to_le_bytes());
        w.extend(std::iter::repeat_n(7u8, 1000));
        while (w.len() - 4) % 8 != 0 {
            w.push(0);
        }
        w.extend_from_slice(&2.5f64.to_le_bytes());
        let mut need = Need::none(&s);
        need.mark(Schema::ROOT, 2);
        let v = Decoder::new(s.clone(), need, Wire::Cdr, 10)
            .decode(&w)
            .expect("decodes");
        assert_eq!(
            v,
            Value::Msg(vec![Value::Skipped, Value::Skipped, Value::Float(2.5)])
        );
        // Decoded, the same sequence is over the limit.
        let e = Decoder::new(s.clone(), Need::all(&s), Wire::Cdr, 10)
            .decode(&w)
            .expect_err("limit");
        assert!(e.reason.contains("limit of 10"), "{e}");
    }

    #[test]
    fn ros1_wire_has_no_alignment_and_plain_strings() {
        let s = Schema::parse("p/T", "uint8 a\ntime t\nstring s\nfloat32[] v\n").expect("schema");
        let mut w = vec![3u8];
        w.extend_from_slice(&10u32.to_le_bytes());
        w.extend_from_slice(&5u32.to_le_bytes());
        w.extend_from_slice(&2u32.to_le_bytes());
        w.extend_from_slice(b"hi");
        w.extend_from_slice(&1u32.to_le_bytes());
        w.extend_from_slice(&0.5f32.to_le_bytes());
        let v = Decoder::new(s.clone(), Need::all(&s), Wire::Ros1, 10)
            .decode(&w)
            .expect("decodes");
        assert_eq!(
            v,
            Value::Msg(vec![
                Value::UInt(3),
                Value::Nanos(10_000_000_005),
                Value::Str("hi".into()),
                Value::Array(vec![Value::Float(0.5)]),
            ])
        );
    }

    #[test]
    fn lengths_beyond_the_payload_or_the_limit_are_errors() {
        let s =
            Schema::parse("p/T", "p/E[] items\n===\nMSG: p/E\nfloat64 x\nstring n\n").expect("s");
        let mut w = vec![0u8, 1, 0, 0];
        w.extend_from_slice(&5u32.to_le_bytes());
        let d = Decoder::new(s.clone(), Need::all(&s), Wire::Cdr, 3);
        let e = d.decode(&w).expect_err("limit");
        assert!(e.reason.contains("limit of 3") && e.field == "items", "{e}");
        let d = Decoder::new(s.clone(), Need::all(&s), Wire::Cdr, 100);
        let e = d.decode(&w).expect_err("short");
        assert!(e.field.starts_with("items[0]"), "{e}");
        let e = d.decode(&[0, 7, 0, 0]).expect_err("xcdr2");
        assert!(e.reason.contains("XCDR2"), "{e}");
    }

    type Msg = (Vec<(f64, String, Vec<i8>)>, Vec<String>, [f32; 3]);

    /// `p/E[] items, string[] names, float32[3] v` on the ROS 1 wire.
    fn ros1_bytes((items, names, v): &Msg) -> Vec<u8> {
        let mut w = Vec::new();
        let s = |w: &mut Vec<u8>, t: &str| {
            w.extend_from_slice(&(t.len() as u32).to_le_bytes());
            w.extend_from_slice(t.as_bytes());
        };
        w.extend_from_slice(&(items.len() as u32).to_le_bytes());
        for (x, n, k) in items {
            w.extend_from_slice(&x.to_le_bytes());
            s(&mut w, n);
            w.extend_from_slice(&(k.len() as u32).to_le_bytes());
            w.extend(k.iter().map(|b| *b as u8));
        }
        w.extend_from_slice(&(names.len() as u32).to_le_bytes());
        for n in names {
            s(&mut w, n);
        }
        for x in v {
            w.extend_from_slice(&x.to_le_bytes());
        }
        w
    }

    fn msg() -> impl proptest::strategy::Strategy<Value = Msg> {
        use proptest::prelude::*;
        (
            proptest::collection::vec(
                (
                    any::<f64>(),
                    "[a-z]{0,6}",
                    proptest::collection::vec(any::<i8>(), 0..4),
                ),
                0..4,
            ),
            proptest::collection::vec("[a-zA-Z/_]{0,9}", 0..3),
            any::<[f32; 3]>(),
        )
    }

    proptest::proptest! {
        /// Decoding into a reused value (of another shape: arrays longer
        /// and shorter, strings shorter and longer) gives what a fresh
        /// decode gives, whatever fields are needed.
        #[test]
        fn decoding_into_a_reused_value_equals_a_fresh_decode(ms in proptest::collection::vec(msg(), 1..5), only_names in proptest::bool::ANY) {
            let s = Schema::parse("p/T", "p/E[] items\nstring[] names\nfloat32[3] v\n===\nMSG: p/E\nfloat64 x\nstring n\nint8[] k\n").expect("s");
            let need = if only_names {
                let mut n = Need::none(&s);
                n.mark(Schema::ROOT, 1);
                n
            } else {
                Need::all(&s)
            };
            let d = Decoder::new(s.clone(), need, Wire::Ros1, 1000);
            let mut slot = Value::Skipped;
            for m in &ms {
                let b = ros1_bytes(m);
                let fresh = d.decode(&b).expect("fresh");
                d.decode_into(&b, &mut slot).expect("reused");
                // Bitwise, so NaN floats compare too.
                proptest::prop_assert_eq!(format!("{slot:?}"), format!("{fresh:?}"));
                let Value::Msg(f) = &fresh else { panic!() };
                let Value::Array(names) = &f[1] else { panic!() };
                proptest::prop_assert_eq!(names.len(), m.1.len());
            }
            // A payload that fails leaves a value the next decode repairs.
            let b = ros1_bytes(&ms[0]);
            proptest::prop_assert!(d.decode_into(&b[..b.len() - 1], &mut slot).is_err());
            d.decode_into(&b, &mut slot).expect("again");
            proptest::prop_assert_eq!(format!("{slot:?}"), format!("{:?}", d.decode(&b).expect("fresh")));
        }

        #[test]
        fn arbitrary_bytes_never_panic(b in proptest::collection::vec(proptest::prelude::any::<u8>(), 0..300)) {
            let s = Schema::parse("p/T", "p/E[] items\nstring[] names\nfloat32[3] v\n===\nMSG: p/E\nfloat64 x\nstring n\nint8[] k\n").expect("s");
            let d = Decoder::new(s.clone(), Need::all(&s), Wire::Cdr, 1000);
            let _ = d.decode(&b);
            let r = Decoder::new(s.clone(), Need::none(&s), Wire::Ros1, 1000);
            let _ = r.decode(&b);
        }
    }
}

//! Messages read from their own definitions: the definition text a
//! recording carries ([`schema`]), payloads decoded by it ([`decode`]), and
//! Foxglove message paths that say where the worker is ([`path`]).
//! [`Extract`] ties them together for one channel: built once from the
//! channel's schema, it turns each payload into the positions (and person
//! ids) the paths name, plus the header stamp. Pure.

pub mod decode;
pub mod library;
pub mod path;
pub mod schema;

use decode::{Decoder, Need, Value, Wire};
use path::{check, Checked, Leaf, MessagePath, PathError, PersonId, Step, Want};
use schema::{Arity, Elem, Prim, Schema, SchemaError};

/// Why a channel cannot be read with the given paths.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ExtractError {
    /// The definition text does not parse.
    #[error(transparent)]
    Schema(#[from] SchemaError),
    /// A path does not fit the type.
    #[error(transparent)]
    Path(#[from] PathError),
}

/// How to find the worker (or every person) in a channel's messages.
#[derive(Debug, Clone, PartialEq)]
pub struct Selector {
    /// The worker path.
    pub worker: MessagePath,
    /// The person-id path relative to each element of the worker path's
    /// last slice (`.id`), as written and parsed.
    pub person_id: Option<(String, Vec<Step>)>,
    /// Integer ids are divided by this (skeleton markers: body*100 + joint).
    pub person_id_divisor: Option<i64>,
}

/// One channel's decoder with its checked paths.
#[derive(Debug, Clone)]
pub struct Extract {
    decoder: Decoder,
    worker: Checked,
    id: Option<Checked>,
    divisor: Option<i64>,
    /// (header field, stamp field) indices in the root, when it has a header stamp.
    stamp: Option<(usize, usize)>,
    /// (header field, frame_id field) indices in the root.
    frame: Option<(usize, usize)>,
    /// Without a root header: (header, stamp) indices in the elements of
    /// the path's last slice.
    element_stamp: Option<(usize, usize)>,
}

/// A payload's stamp and its values, each with its person id.
pub type Values = (Option<i64>, Vec<(Option<PersonId>, ExportValue)>);

/// One exported value.
#[derive(Debug, Clone, PartialEq)]
pub enum ExportValue {
    /// A position (x, y, z).
    Point([f64; 3]),
    /// A float.
    Float(f64),
    /// A signed integer (ROS 1 time/duration as ns).
    Int(i64),
    /// An unsigned integer.
    UInt(u64),
    /// A string.
    Text(String),
    /// A boolean.
    Bool(bool),
}

/// What one payload holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Positions {
    /// The header stamp, ns (None without a header).
    pub stamp_ns: Option<i64>,
    /// The header's frame id (None without a header).
    pub frame_id: Option<String>,
    /// Each position with its person id (None without an id path).
    pub items: Vec<(Option<PersonId>, [f64; 3])>,
    /// Positions whose id path yielded no id (skipped).
    pub without_id: usize,
    /// The last decoded message, kept for its buffers.
    tree: Value,
}

impl Extract {
    /// Parses the channel's definition and checks the selector against it.
    pub fn new(
        type_name: &str,
        schema_text: &str,
        wire: Wire,
        sel: &Selector,
        max_array: usize,
    ) -> Result<Self, ExtractError> {
        Self::with_want(type_name, schema_text, wire, sel, max_array, Want::Position)
    }

    /// [`Extract::new`] for a path ending on a position or (`Want::Any`)
    /// any primitive, for [`Extract::values`].
    pub fn with_want(
        type_name: &str,
        schema_text: &str,
        wire: Wire,
        sel: &Selector,
        max_array: usize,
        want: Want,
    ) -> Result<Self, ExtractError> {
        let s = Schema::parse_dialect(type_name, schema_text, wire.dialect())?;
        let mut need = Need::none(&s);
        let path_text = sel.worker.to_string();
        let worker = check(
            &s,
            &path_text,
            &sel.worker.steps,
            Elem::Msg(Schema::ROOT),
            want,
            &mut need,
        )?;
        let id = match &sel.person_id {
            Some((text, steps)) => {
                let c = check(&s, text, steps, worker.anchor, Want::Id, &mut need)?;
                if sel.person_id_divisor.is_some() && c.leaf != path::Leaf::Integer {
                    return Err(PathError {
                        path: text.clone(),
                        message: "a divisor needs an integer id".into(),
                    }
                    .into());
                }
                Some(c)
            }
            None => None,
        };
        let stamp = header_stamp(&s, &mut need);
        // Types without a root header (MarkerArray): the elements' own stamp.
        let element_stamp = match (stamp, worker.anchor) {
            (None, Elem::Msg(t)) if t != Schema::ROOT => header_stamp_of(&s, t, &mut need),
            _ => None,
        };
        let frame = header_frame(&s, &mut need);
        Ok(Self {
            decoder: Decoder::new(s, need, wire, max_array),
            worker,
            id,
            divisor: sel.person_id_divisor,
            stamp,
            frame,
            element_stamp,
        })
    }

    /// The channel's schema.
    pub fn schema(&self) -> &Schema {
        self.decoder.schema()
    }

    /// What the path ends on.
    pub fn leaf(&self) -> Leaf {
        self.worker.leaf
    }

    /// Decodes one payload: its stamp and every value the path reaches,
    /// each with its person id (export).
    pub fn values(&self, payload: &[u8]) -> Result<Values, decode::DecodeError> {
        let v = self.decoder.decode(payload)?;
        let mut stamp = self.stamp.and_then(|(h, st)| stamp_of(&v, h, st));
        let mut hits = Vec::new();
        self.worker.eval(&v, &mut hits);
        if stamp.is_none() {
            if let (Some((h, st)), Some((_, anchor))) = (self.element_stamp, hits.first()) {
                stamp = stamp_of(anchor, h, st);
            }
        }
        let mut out = Vec::with_capacity(hits.len());
        let mut ids = Vec::new();
        for (x, anchor) in hits {
            let id = self.id.as_ref().and_then(|c| {
                ids.clear();
                c.eval(anchor, &mut ids);
                ids.first().and_then(|(v, _)| c.person_id(v, self.divisor))
            });
            let val = match self.worker.leaf {
                Leaf::Point { .. } | Leaf::Vector => match self.worker.position(x) {
                    Some(p) => ExportValue::Point(p),
                    None => continue,
                },
                _ => match x {
                    Value::Str(s) => ExportValue::Text(s.clone()),
                    Value::Bool(b) => ExportValue::Bool(*b),
                    Value::Nanos(n) => ExportValue::Int(*n),
                    Value::Int(i) => ExportValue::Int(*i),
                    Value::UInt(u) => ExportValue::UInt(*u),
                    Value::Float(f) => ExportValue::Float(*f),
                    _ => continue,
                },
            };
            out.push((id, val));
        }
        Ok((stamp, out))
    }

    /// Decodes one payload into `out` (cleared first). The decoded tree,
    /// the frame id and the list of items are reused from the last call,
    /// so a channel of same-shaped messages decodes without allocating.
    pub fn extract(&self, payload: &[u8], out: &mut Positions) -> Result<(), decode::DecodeError> {
        let Positions {
            stamp_ns,
            frame_id,
            items,
            without_id,
            tree,
        } = out;
        items.clear();
        *without_id = 0;
        self.decoder.decode_into(payload, tree)?;
        let v: &Value = tree;
        *stamp_ns = self.stamp.and_then(|(h, st)| stamp_of(v, h, st));
        let frame = self.frame.and_then(|(h, fi)| match v {
            Value::Msg(f) => match f.get(h) {
                Some(Value::Msg(hf)) => match hf.get(fi) {
                    Some(Value::Str(s)) => Some(s.as_str()),
                    _ => None,
                },
                _ => None,
            },
            _ => None,
        });
        match (frame, frame_id.as_mut()) {
            (Some(s), Some(f)) => {
                f.clear();
                f.push_str(s);
            }
            (Some(s), None) => *frame_id = Some(s.to_owned()),
            (None, _) => *frame_id = None,
        }
        let mut first = true;
        self.worker.for_each(v, &mut |pos, anchor| {
            if std::mem::take(&mut first) && stamp_ns.is_none() {
                if let Some((h, st)) = self.element_stamp {
                    *stamp_ns = stamp_of(anchor, h, st);
                }
            }
            let Some(p) = self.worker.position(pos) else {
                return;
            };
            let id = match &self.id {
                None => None,
                Some(c) => match c.first(anchor).and_then(|x| c.person_id(x, self.divisor)) {
                    Some(id) => Some(id),
                    None => {
                        *without_id += 1;
                        return;
                    }
                },
            };
            items.push((id, p));
        });
        Ok(())
    }
}

/// The root's `header.stamp` (ROS 2 `builtin_interfaces/Time` or ROS 1
/// `time`), marked as needed.
pub(crate) fn header_stamp(s: &Schema, need: &mut Need) -> Option<(usize, usize)> {
    header_stamp_of(s, Schema::ROOT, need)
}

/// `header.stamp` of type `ty`, marked as needed.
fn header_stamp_of(s: &Schema, ty: usize, need: &mut Need) -> Option<(usize, usize)> {
    let (h, hf) = s.types[ty].field("header")?;
    let (Elem::Msg(ht), Arity::One) = (hf.elem, hf.arity) else {
        return None;
    };
    let (st, sf) = s.types[ht].field("stamp")?;
    match sf.elem {
        Elem::Msg(t) if s.types[t].fields.len() == 2 => need.mark_all(s, t),
        Elem::Prim(Prim::Time) => {}
        _ => return None,
    }
    need.mark(ty, h);
    need.mark(ht, st);
    Some((h, st))
}

/// The root's `header.frame_id`, marked as needed.
fn header_frame(s: &Schema, need: &mut Need) -> Option<(usize, usize)> {
    let (h, hf) = s.root().field("header")?;
    let (Elem::Msg(ht), Arity::One) = (hf.elem, hf.arity) else {
        return None;
    };
    let (fi, ff) = s.types[ht].field("frame_id")?;
    if ff.elem != Elem::Prim(Prim::String) || ff.arity != Arity::One {
        return None;
    }
    need.mark(Schema::ROOT, h);
    need.mark(ht, fi);
    Some((h, fi))
}

pub(crate) fn stamp_of(v: &Value, h: usize, st: usize) -> Option<i64> {
    let Value::Msg(f) = v else { return None };
    let Value::Msg(hf) = f.get(h)? else {
        return None;
    };
    match hf.get(st)? {
        Value::Nanos(ns) => Some(*ns),
        Value::Msg(t) => {
            let sec = t.first()?.as_f64()? as i64;
            let ns = t.get(1)?.as_f64()? as i64;
            Some(sec * 1_000_000_000 + ns)
        }
        _ => None,
    }
}

/// Every message path that names a position in `type_name` (what a user
/// writes after the topic), with `[:]` for arrays, and the integer or
/// string fields beside each array element (person-id candidates).
pub fn position_paths(
    type_name: &str,
    text: &str,
) -> Result<Vec<(String, Vec<String>)>, SchemaError> {
    let s = Schema::parse(type_name, text)?;
    let mut out = Vec::new();
    fn visit(
        s: &Schema,
        t: usize,
        prefix: &str,
        ids: &[String],
        depth: usize,
        out: &mut Vec<(String, Vec<String>)>,
    ) {
        if depth > 8 {
            return;
        }
        let def = &s.types[t];
        let is_point = ["x", "y"].iter().all(|n| {
            def.field(n).is_some_and(|(_, f)| {
                f.arity == Arity::One && matches!(f.elem, Elem::Prim(p) if p.is_numeric())
            })
        });
        if is_point && !prefix.is_empty() {
            out.push((prefix.to_string(), ids.to_vec()));
            return;
        }
        for f in &def.fields {
            let arr = if f.arity == Arity::One { "" } else { "[:]" };
            let p = format!("{prefix}.{}{arr}", f.name);
            match f.elem {
                Elem::Msg(m) => {
                    let here: Vec<String> = if arr.is_empty() {
                        ids.to_vec()
                    } else {
                        s.types[m]
                            .fields
                            .iter()
                            .filter(|g| g.arity == Arity::One && matches!(g.elem, Elem::Prim(p) if p.is_integer() || p == Prim::String))
                            .map(|g| format!(".{}", g.name))
                            .collect()
                    };
                    visit(s, m, &p, &here, depth + 1, out);
                }
                Elem::Prim(pr)
                    if pr.is_numeric()
                        && matches!(f.arity, Arity::Fixed(n) if (2..=3).contains(&n)) =>
                {
                    out.push((p.trim_end_matches("[:]").to_string(), ids.to_vec()));
                }
                _ => {}
            }
        }
    }
    visit(&s, Schema::ROOT, "", &[], 0, &mut out);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::cdr;

    #[test]
    fn point_stamped_through_the_dynamic_path_equals_the_fast_path() {
        let sel = Selector {
            worker: MessagePath::parse("/worker.point").expect("path"),
            person_id: None,
            person_id_divisor: None,
        };
        let x = Extract::new(
            "geometry_msgs/msg/PointStamped",
            cdr::schema::POINT_STAMPED,
            Wire::Cdr,
            &sel,
            1000,
        )
        .expect("extract");
        let mut out = Positions::default();
        for (i, (px, py)) in [(1.5, -2.0), (0.1, 1e-7), (-1234.5678901234567, 5e-324)]
            .into_iter()
            .enumerate()
        {
            let m = cdr::PointStamped {
                header: cdr::Header {
                    sec: 1_700_000_000 + i as i32,
                    nanosec: 9,
                    frame_id: "cell".into(),
                },
                point: [px, py, 0.25],
            };
            let b = cdr::encode_point_stamped(&m);
            x.extract(&b, &mut out).expect("decodes");
            let (stamp, fx, fy, fz) = cdr::decode_stamped_xy(&b).expect("fast path");
            assert_eq!(out.stamp_ns, Some(stamp));
            assert_eq!(out.items, vec![(None, [fx, fy, fz])]);
            assert_eq!(fx.to_bits(), px.to_bits());
        }
    }

    #[test]
    fn lists_position_paths_with_id_candidates() {
        let text = "std_msgs/Header header\npeople_msgs/Person[] people\n===\nMSG: people_msgs/Person\nstring name\ngeometry_msgs/Point position\nfloat32[3] extent\n===\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n";
        let p = position_paths("people_msgs/People", text).expect("schema");
        assert_eq!(
            p,
            vec![
                (".people[:].position".to_string(), vec![".name".to_string()]),
                (".people[:].extent".to_string(), vec![".name".to_string()]),
            ]
        );
    }
}

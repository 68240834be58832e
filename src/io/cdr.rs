//! OMG CDR (XCDR1, as ROS 2 writes it) decoders and encoders for the message
//! types coworker reads: `geometry_msgs/msg/PointStamped`, `PoseStamped` and
//! `sensor_msgs/msg/JointState`.
//!
//! A payload starts with a 4-byte encapsulation header (`00 01 00 00` for
//! little-endian CDR, `00 00 ..` for big-endian); primitive fields are aligned to
//! their size counted from the byte after that header. XCDR2 payloads
//! (encapsulation ids 0x0006..0x000b) are rejected with a clear error.

/// A payload that does not decode as the expected type.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CdrError {
    /// The payload ended before a field.
    #[error("payload ends at byte {offset} while reading {field} (need {need} more bytes)")]
    Short {
        /// Offset in the payload, bytes.
        offset: usize,
        /// Field being read.
        field: &'static str,
        /// Bytes missing.
        need: usize,
    },
    /// The encapsulation header is not plain CDR.
    #[error("unsupported CDR encapsulation {id:#06x}: {reason}")]
    Encapsulation {
        /// The encapsulation id.
        id: u16,
        /// Why it is not supported.
        reason: &'static str,
    },
    /// A string is not NUL-terminated UTF-8 or has an absurd length.
    #[error("bad string at byte {offset}: {reason}")]
    BadString {
        /// Offset in the payload, bytes.
        offset: usize,
        /// What is wrong.
        reason: &'static str,
    },
    /// A sequence length exceeds what the payload can hold.
    #[error("sequence length {len} at byte {offset} exceeds the payload")]
    BadLength {
        /// Offset in the payload, bytes.
        offset: usize,
        /// Declared element count.
        len: u32,
    },
}

/// `builtin_interfaces/msg/Time` + `frame_id` of a `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Header {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nanosec: u32,
    /// Frame id.
    pub frame_id: String,
}

impl Header {
    /// The stamp in nanoseconds (may be negative for pre-epoch stamps).
    pub fn stamp_ns(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }
}

/// `geometry_msgs/msg/PointStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointStamped {
    /// Header.
    pub header: Header,
    /// Point, m.
    pub point: [f64; 3],
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PoseStamped {
    /// Header.
    pub header: Header,
    /// Position, m.
    pub position: [f64; 3],
    /// Orientation quaternion (x, y, z, w).
    pub orientation: [f64; 4],
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct JointState {
    /// Header.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions, rad.
    pub position: Vec<f64>,
    /// Velocities, rad/s.
    pub velocity: Vec<f64>,
    /// Efforts, N m.
    pub effort: Vec<f64>,
}

/// A little cursor over a CDR payload body.
struct Reader<'a> {
    buf: &'a [u8],
    /// Position in `buf` (which starts after the encapsulation header).
    pos: usize,
    le: bool,
}

impl<'a> Reader<'a> {
    fn new(payload: &'a [u8]) -> Result<Self, CdrError> {
        if payload.len() < 4 {
            return Err(CdrError::Short {
                offset: 0,
                field: "encapsulation header",
                need: 4 - payload.len(),
            });
        }
        let id = u16::from_be_bytes([payload[0], payload[1]]);
        let le = match id {
            0x0000 => false,
            0x0001 => true,
            0x0002 | 0x0003 => {
                return Err(CdrError::Encapsulation {
                    id,
                    reason: "parameter-list CDR (PL_CDR) is not supported",
                })
            }
            0x0006..=0x000b => {
                return Err(CdrError::Encapsulation {
                    id,
                    reason: "XCDR2 is not supported; record with the default ROS 2 CDR (XCDR1) serialisation",
                })
            }
            _ => {
                return Err(CdrError::Encapsulation {
                    id,
                    reason: "not a CDR encapsulation id",
                })
            }
        };
        Ok(Self {
            buf: &payload[4..],
            pos: 0,
            le,
        })
    }

    #[inline]
    fn take<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        // Align to N (N is 1, 2, 4 or 8).
        let aligned = (self.pos + N - 1) & !(N - 1);
        let end = aligned + N;
        if end > self.buf.len() {
            return Err(CdrError::Short {
                offset: 4 + self.pos,
                field,
                need: end - self.buf.len(),
            });
        }
        let mut out = [0u8; N];
        out.copy_from_slice(&self.buf[aligned..end]);
        self.pos = end;
        Ok(out)
    }

    #[inline]
    fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        let b = self.take::<4>(field)?;
        Ok(if self.le {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    #[inline]
    fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        Ok(self.u32(field)? as i32)
    }

    #[inline]
    fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        let b = self.take::<8>(field)?;
        Ok(if self.le {
            f64::from_le_bytes(b)
        } else {
            f64::from_be_bytes(b)
        })
    }

    fn string(&mut self) -> Result<String, CdrError> {
        let start = 4 + self.pos;
        let len = self.u32("string length")? as usize;
        if len == 0 {
            // Some writers emit an empty string without the NUL.
            return Ok(String::new());
        }
        if len > self.buf.len() - self.pos {
            return Err(CdrError::BadString {
                offset: start,
                reason: "length exceeds the payload",
            });
        }
        let bytes = &self.buf[self.pos..self.pos + len];
        self.pos += len;
        let Some((&0, body)) = bytes.split_last() else {
            return Err(CdrError::BadString {
                offset: start,
                reason: "not NUL-terminated",
            });
        };
        std::str::from_utf8(body)
            .map(str::to_owned)
            .map_err(|_| CdrError::BadString {
                offset: start,
                reason: "not UTF-8",
            })
    }

    /// Skips a string without allocating (hot path).
    #[inline]
    fn skip_string(&mut self) -> Result<(), CdrError> {
        let start = 4 + self.pos;
        let len = self.u32("string length")? as usize;
        if len > self.buf.len() - self.pos {
            return Err(CdrError::BadString {
                offset: start,
                reason: "length exceeds the payload",
            });
        }
        self.pos += len;
        Ok(())
    }

    fn seq_len(&mut self, elem: usize) -> Result<usize, CdrError> {
        let offset = 4 + self.pos;
        let len = self.u32("sequence length")?;
        if (len as usize).saturating_mul(elem) > self.buf.len() - self.pos {
            return Err(CdrError::BadLength { offset, len });
        }
        Ok(len as usize)
    }

    fn f64_seq(&mut self) -> Result<Vec<f64>, CdrError> {
        let n = self.seq_len(8)?;
        (0..n).map(|_| self.f64("float64[]")).collect()
    }

    fn header(&mut self) -> Result<Header, CdrError> {
        let sec = self.i32("header.stamp.sec")?;
        let nanosec = self.u32("header.stamp.nanosec")?;
        let frame_id = self.string()?;
        Ok(Header {
            sec,
            nanosec,
            frame_id,
        })
    }

    fn point(&mut self) -> Result<[f64; 3], CdrError> {
        Ok([self.f64("x")?, self.f64("y")?, self.f64("z")?])
    }
}

/// Decodes a `geometry_msgs/msg/PointStamped`.
pub fn decode_point_stamped(payload: &[u8]) -> Result<PointStamped, CdrError> {
    let mut r = Reader::new(payload)?;
    let header = r.header()?;
    let point = r.point()?;
    Ok(PointStamped { header, point })
}

/// Decodes a `geometry_msgs/msg/PoseStamped`.
pub fn decode_pose_stamped(payload: &[u8]) -> Result<PoseStamped, CdrError> {
    let mut r = Reader::new(payload)?;
    let header = r.header()?;
    let position = r.point()?;
    let orientation = [r.f64("qx")?, r.f64("qy")?, r.f64("qz")?, r.f64("qw")?];
    Ok(PoseStamped {
        header,
        position,
        orientation,
    })
}

/// Decodes a `sensor_msgs/msg/JointState`.
pub fn decode_joint_state(payload: &[u8]) -> Result<JointState, CdrError> {
    let mut r = Reader::new(payload)?;
    let header = r.header()?;
    let n = r.seq_len(5)?; // each name needs at least a length and a NUL
    let name = (0..n).map(|_| r.string()).collect::<Result<Vec<_>, _>>()?;
    let position = r.f64_seq()?;
    let velocity = r.f64_seq()?;
    let effort = r.f64_seq()?;
    Ok(JointState {
        header,
        name,
        position,
        velocity,
        effort,
    })
}

/// The stamp and x, y of a PointStamped or PoseStamped without allocating the
/// frame id (the ingest hot path). Both types start header, then x, y, z.
#[inline]
pub fn decode_stamped_xy(payload: &[u8]) -> Result<(i64, f64, f64, f64), CdrError> {
    let mut r = Reader::new(payload)?;
    let sec = r.i32("header.stamp.sec")?;
    let nanosec = r.u32("header.stamp.nanosec")?;
    r.skip_string()?;
    let [x, y, z] = r.point()?;
    Ok((sec as i64 * 1_000_000_000 + nanosec as i64, x, y, z))
}

/// [`decode_stamped_xy`] for the ROS 1 serialisation (a ROS 1 bag): little
/// endian, no alignment, `Header` = uint32 seq, time (uint32 sec, uint32
/// nsec), string (uint32 length, bytes).
#[inline]
pub fn decode_stamped_xy_ros1(payload: &[u8]) -> Result<(i64, f64, f64, f64), CdrError> {
    let short = |offset: usize, field: &'static str, need: usize| CdrError::Short {
        offset,
        field,
        need: need.saturating_sub(payload.len().saturating_sub(offset)),
    };
    let u32_at = |i: usize, field| {
        payload
            .get(i..i + 4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .ok_or_else(|| short(i, field, 4))
    };
    let sec = u32_at(4, "header.stamp.secs")?;
    let nsec = u32_at(8, "header.stamp.nsecs")?;
    let len = u32_at(12, "header.frame_id")?;
    let at = 16usize
        .checked_add(len as usize)
        .filter(|&a| a <= payload.len())
        .ok_or(CdrError::BadLength { offset: 12, len })?;
    let f = |i: usize, field| {
        payload
            .get(i..i + 8)
            .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
            .ok_or_else(|| short(i, field, 8))
    };
    let (x, y, z) = (f(at, "x")?, f(at + 8, "y")?, f(at + 16, "z")?);
    Ok((sec as i64 * 1_000_000_000 + nsec as i64, x, y, z))
}

/// Little-endian CDR writer.
#[derive(Debug, Default)]
pub struct Writer {
    buf: Vec<u8>,
}

impl Writer {
    /// Starts a payload with the little-endian CDR encapsulation header.
    pub fn new() -> Self {
        let mut buf = Vec::with_capacity(64);
        buf.extend_from_slice(&[0, 1, 0, 0]);
        Self { buf }
    }
    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }
    /// Writes a uint32.
    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// Writes an int32.
    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.u32(v as u32)
    }
    /// Writes a float64.
    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }
    /// Writes a string (length includes the NUL).
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }
    /// Writes a std_msgs/Header.
    pub fn header(&mut self, h: &Header) -> &mut Self {
        self.i32(h.sec).u32(h.nanosec).string(&h.frame_id)
    }
    /// Writes a float64 sequence.
    pub fn f64_seq(&mut self, v: &[f64]) -> &mut Self {
        self.u32(v.len() as u32);
        for x in v {
            self.f64(*x);
        }
        self
    }
    /// The finished payload.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Encodes a `geometry_msgs/msg/PointStamped`.
pub fn encode_point_stamped(m: &PointStamped) -> Vec<u8> {
    let mut w = Writer::new();
    w.header(&m.header)
        .f64(m.point[0])
        .f64(m.point[1])
        .f64(m.point[2]);
    w.finish()
}

/// Encodes a `sensor_msgs/msg/JointState`.
pub fn encode_joint_state(m: &JointState) -> Vec<u8> {
    let mut w = Writer::new();
    w.header(&m.header).u32(m.name.len() as u32);
    for n in &m.name {
        w.string(n);
    }
    w.f64_seq(&m.position)
        .f64_seq(&m.velocity)
        .f64_seq(&m.effort);
    w.finish()
}

/// Converts nanoseconds to a ROS time (sec, nanosec), flooring.
pub fn ns_to_time(ns: i64) -> (i32, u32) {
    let sec = ns.div_euclid(1_000_000_000);
    let nsec = ns.rem_euclid(1_000_000_000);
    (sec as i32, nsec as u32)
}

/// The ROS 2 message definitions (`ros2msg` schema text) of the types coworker writes.
pub mod schema {
    /// `geometry_msgs/msg/PointStamped` with its dependencies.
    pub const POINT_STAMPED: &str = "std_msgs/Header header\ngeometry_msgs/Point point\n\
================================================================================\n\
MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
================================================================================\n\
MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n\
================================================================================\n\
MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n";
    /// `sensor_msgs/msg/JointState` with its dependencies.
    pub const JOINT_STATE: &str = "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n\
================================================================================\n\
MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n\
================================================================================\n\
MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n";
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn point_stamped_layout_matches_ros2() {
        // 52 bytes: header 4 | sec 4 | nsec 4 | len 4 | "cell\0" | 3 pad | 24.
        let m = PointStamped {
            header: Header {
                sec: 1_700_000_000,
                nanosec: 5,
                frame_id: "cell".into(),
            },
            point: [1.5, -2.25, 0.0],
        };
        let b = encode_point_stamped(&m);
        assert_eq!(b.len(), 52);
        assert_eq!(&b[..4], &[0, 1, 0, 0]);
        assert_eq!(decode_point_stamped(&b).expect("decodes"), m);
        assert_eq!(
            decode_stamped_xy(&b).expect("decodes"),
            (1_700_000_000_000_000_005, 1.5, -2.25, 0.0)
        );
    }

    #[test]
    fn big_endian_is_decoded() {
        let mut b = vec![0u8, 0, 0, 0];
        b.extend_from_slice(&7i32.to_be_bytes());
        b.extend_from_slice(&9u32.to_be_bytes());
        b.extend_from_slice(&1u32.to_be_bytes());
        b.push(0);
        b.extend_from_slice(&[0, 0, 0]);
        for v in [1.0f64, 2.0, 3.0] {
            b.extend_from_slice(&v.to_be_bytes());
        }
        let m = decode_point_stamped(&b).expect("decodes");
        assert_eq!(m.header.sec, 7);
        assert_eq!(m.point, [1.0, 2.0, 3.0]);
    }

    #[test]
    fn xcdr2_and_garbage_are_rejected() {
        let e = decode_point_stamped(&[0, 7, 0, 0, 1, 2, 3]).expect_err("xcdr2");
        assert!(e.to_string().contains("XCDR2"), "{e}");
        assert!(decode_point_stamped(&[0, 1]).is_err());
        let mut b = encode_point_stamped(&PointStamped::default());
        b.truncate(b.len() - 3);
        assert!(matches!(
            decode_point_stamped(&b),
            Err(CdrError::Short { .. })
        ));
    }

    #[test]
    fn joint_state_round_trip_with_empty_arrays() {
        let m = JointState {
            header: Header {
                sec: 1,
                nanosec: 2,
                frame_id: String::new(),
            },
            name: vec!["shoulder".into(), "elbow".into()],
            position: vec![0.1, -0.2],
            velocity: vec![],
            effort: vec![],
        };
        assert_eq!(decode_joint_state(&encode_joint_state(&m)).expect("ok"), m);
    }

    proptest! {
        #[test]
        fn decoding_arbitrary_bytes_never_panics(b in proptest::collection::vec(any::<u8>(), 0..200)) {
            let _ = decode_point_stamped(&b);
            let _ = decode_pose_stamped(&b);
            let _ = decode_joint_state(&b);
            let _ = decode_stamped_xy(&b);
        }

        #[test]
        fn point_round_trip(sec in any::<i32>(), ns in any::<u32>(), id in "[a-z/_]{0,12}", x in any::<f64>(), y in any::<f64>()) {
            let m = PointStamped { header: Header { sec, nanosec: ns, frame_id: id }, point: [x, y, 0.5] };
            let d = decode_point_stamped(&encode_point_stamped(&m)).expect("round trip");
            prop_assert_eq!(d.header, m.header);
            prop_assert_eq!(d.point[0].to_bits(), x.to_bits());
            prop_assert_eq!(d.point[1].to_bits(), y.to_bits());
        }
    }
}

//! Coordinate frames as a recording's `/tf` and `/tf_static` publish them
//! (`tf2_msgs/TFMessage`): a buffer of parent -> child transforms over time,
//! and lookups that chain them between any two frames of one tree, at a
//! time (dynamic transforms interpolated: translation linearly, rotation by
//! slerp; static ones as published). Pure.

use super::msg::decode::{Decoder, Need, Value, Wire};
use super::msg::schema::Schema;
use std::collections::BTreeMap;

/// A rigid transform: rotate by the unit quaternion `q` (x, y, z, w), then
/// translate by `t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Translation, m.
    pub t: [f64; 3],
    /// Rotation (x, y, z, w).
    pub q: [f64; 4],
}

fn qmul(a: [f64; 4], b: [f64; 4]) -> [f64; 4] {
    let [ax, ay, az, aw] = a;
    let [bx, by, bz, bw] = b;
    [
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    ]
}

impl Transform {
    /// The identity.
    pub const IDENTITY: Self = Self {
        t: [0.0; 3],
        q: [0.0, 0.0, 0.0, 1.0],
    };

    /// `q` normalised (a recorded quaternion is rarely exactly unit).
    pub fn new(t: [f64; 3], q: [f64; 4]) -> Self {
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let q = if n > 0.0 && n.is_finite() {
            q.map(|v| v / n)
        } else {
            [0.0, 0.0, 0.0, 1.0]
        };
        Self { t, q }
    }

    /// Rotates `p` by `q`.
    fn rotate(&self, p: [f64; 3]) -> [f64; 3] {
        let [x, y, z, w] = self.q;
        let r = qmul(qmul([x, y, z, w], [p[0], p[1], p[2], 0.0]), [-x, -y, -z, w]);
        [r[0], r[1], r[2]]
    }

    /// The point `p` (in the child frame) in the parent frame.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = self.rotate(p);
        [r[0] + self.t[0], r[1] + self.t[1], r[2] + self.t[2]]
    }

    /// `self` after `inner`: maps inner's child frame to self's parent frame.
    pub fn then(&self, inner: &Self) -> Self {
        Self::new(self.apply(inner.t), qmul(self.q, inner.q))
    }

    /// The inverse.
    pub fn inverse(&self) -> Self {
        let qi = [-self.q[0], -self.q[1], -self.q[2], self.q[3]];
        let inv = Self { t: [0.0; 3], q: qi };
        let t = inv.rotate(self.t);
        Self {
            t: [-t[0], -t[1], -t[2]],
            q: qi,
        }
    }

    /// Interpolates from `a` (s = 0) to `b` (s = 1).
    pub fn lerp(a: &Self, b: &Self, s: f64) -> Self {
        let t = [0, 1, 2].map(|i| a.t[i] + (b.t[i] - a.t[i]) * s);
        let mut qb = b.q;
        let mut dot: f64 = a.q.iter().zip(&qb).map(|(x, y)| x * y).sum();
        if dot < 0.0 {
            qb = qb.map(|v| -v);
            dot = -dot;
        }
        let q = if dot > 0.9995 {
            [0, 1, 2, 3].map(|i| a.q[i] + (qb[i] - a.q[i]) * s)
        } else {
            let th = dot.clamp(-1.0, 1.0).acos();
            let (wa, wb) = (((1.0 - s) * th).sin() / th.sin(), (s * th).sin() / th.sin());
            [0, 1, 2, 3].map(|i| wa * a.q[i] + wb * qb[i])
        };
        Self::new(t, q)
    }
}

/// A lookup that cannot be answered.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TfError {
    /// The frames are not connected (or one is unknown).
    #[error("no transform from frame {from:?} to {to:?}; frames in the recording: {frames}")]
    Unconnected {
        /// Source frame.
        from: String,
        /// Target frame.
        to: String,
        /// Every frame the buffer knows.
        frames: String,
    },
    /// A dynamic transform has no sample near the time.
    #[error(
        "transform {parent:?} -> {child:?} has no sample within {tolerance_ms} ms of {t_ns} ns"
    )]
    Extrapolation {
        /// Parent frame.
        parent: String,
        /// Child frame.
        child: String,
        /// The time asked for, ns.
        t_ns: i64,
        /// How far a sample may be, ms.
        tolerance_ms: i64,
    },
}

#[derive(Debug, Clone, Default)]
struct Edge {
    parent: String,
    is_static: bool,
    /// (stamp ns, transform), by stamp.
    samples: Vec<(i64, Transform)>,
}

/// Transforms over time, keyed by child frame (each frame has one parent).
#[derive(Debug, Clone, Default)]
pub struct Buffer {
    edges: BTreeMap<String, Edge>,
    /// A dynamic transform is used up to this far outside its samples, ns.
    pub tolerance_ns: i64,
}

fn clean(frame: &str) -> &str {
    frame.trim_start_matches('/')
}

impl Buffer {
    /// An empty buffer using samples up to `tolerance_ns` away.
    pub fn new(tolerance_ns: i64) -> Self {
        Self {
            edges: BTreeMap::new(),
            tolerance_ns,
        }
    }

    /// Adds `parent -> child` at `stamp_ns` (static: valid at every time).
    pub fn add(
        &mut self,
        parent: &str,
        child: &str,
        stamp_ns: i64,
        tf: Transform,
        is_static: bool,
    ) {
        // An edge seen before is updated in place (no allocation per sample).
        let child = clean(child);
        if !self.edges.contains_key(child) {
            self.edges.insert(child.to_string(), Default::default());
        }
        let Some(e) = self.edges.get_mut(child) else {
            return;
        };
        let parent = clean(parent);
        if e.parent != parent {
            e.parent.clear();
            e.parent.push_str(parent);
        }
        // A frame republished the other way (static <-> dynamic) starts over.
        if e.is_static != is_static {
            e.samples.clear();
        }
        e.is_static = is_static;
        if is_static {
            e.samples = vec![(stamp_ns, tf)];
            return;
        }
        match e.samples.last() {
            Some((t, _)) if *t > stamp_ns => {
                let i = e.samples.partition_point(|(t, _)| *t <= stamp_ns);
                e.samples.insert(i, (stamp_ns, tf));
            }
            _ => e.samples.push((stamp_ns, tf)),
        }
    }

    /// The parent of `child`, if it has one.
    pub fn parent(&self, child: &str) -> Option<String> {
        self.edges.get(clean(child)).map(|e| e.parent.clone())
    }

    /// Every frame named, sorted.
    pub fn frames(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .edges
            .iter()
            .flat_map(|(c, e)| [c.clone(), e.parent.clone()])
            .collect();
        v.sort();
        v.dedup();
        v
    }

    fn edge_at(&self, child: &str, e: &Edge, t_ns: i64) -> Result<Transform, TfError> {
        let s = &e.samples;
        if e.is_static || s.len() == 1 && (s[0].0 - t_ns).abs() <= self.tolerance_ns {
            return Ok(s[0].1);
        }
        let i = s.partition_point(|(t, _)| *t <= t_ns);
        let far = || TfError::Extrapolation {
            parent: e.parent.clone(),
            child: child.to_string(),
            t_ns,
            tolerance_ms: self.tolerance_ns / 1_000_000,
        };
        match (i.checked_sub(1).and_then(|j| s.get(j)), s.get(i)) {
            (Some(a), Some(b)) => {
                let s = (t_ns - a.0) as f64 / (b.0 - a.0).max(1) as f64;
                Ok(Transform::lerp(&a.1, &b.1, s))
            }
            (Some(a), None) if t_ns - a.0 <= self.tolerance_ns => Ok(a.1),
            (None, Some(b)) if b.0 - t_ns <= self.tolerance_ns => Ok(b.1),
            _ => Err(far()),
        }
    }

    /// `frame` and its ancestors up to the tree's root (at most 64), into
    /// `out` (no allocation: a lookup at every stamp stays cheap); their count.
    fn ancestors<'a>(&'a self, frame: &'a str, out: &mut [&'a str; 64]) -> usize {
        out[0] = clean(frame);
        let mut n = 1;
        while n < out.len() {
            match self.edges.get(out[n - 1]) {
                Some(e) => {
                    out[n] = e.parent.as_str();
                    n += 1;
                }
                None => break,
            }
        }
        n
    }

    /// `frame` -> `up` (an ancestor of it) at `t_ns`, composing only the
    /// edges between them.
    fn up_to(&self, chain: &[&str], up: &str, t_ns: i64) -> Result<Transform, TfError> {
        let mut acc = Transform::IDENTITY;
        for f in chain.iter().take_while(|f| **f != up) {
            let e = &self.edges[*f];
            acc = self.edge_at(f, e, t_ns)?.then(&acc);
        }
        Ok(acc)
    }

    /// The transform mapping points in `from` to points in `to` at `t_ns`,
    /// through their lowest common ancestor (edges above it are not used).
    pub fn lookup(&self, to: &str, from: &str, t_ns: i64) -> Result<Transform, TfError> {
        if clean(to) == clean(from) {
            return Ok(Transform::IDENTITY);
        }
        let (mut ba, mut bb) = ([""; 64], [""; 64]);
        let na = self.ancestors(from, &mut ba);
        let nb = self.ancestors(to, &mut bb);
        let (ca, cb) = (&ba[..na], &bb[..nb]);
        let known = |f: &str| {
            self.edges.contains_key(clean(f)) || self.edges.values().any(|e| e.parent == clean(f))
        };
        let common = ca.iter().find(|f| cb.contains(f));
        let Some(common) = common.filter(|_| known(from) && known(to)) else {
            let frames = self.frames();
            return Err(TfError::Unconnected {
                from: from.to_string(),
                to: to.to_string(),
                frames: if frames.is_empty() {
                    "(none)".into()
                } else {
                    frames.join(", ")
                },
            });
        };
        let a = self.up_to(ca, common, t_ns)?;
        let b = self.up_to(cb, common, t_ns)?;
        Ok(b.inverse().then(&a))
    }
}

/// Decodes `tf2_msgs/TFMessage` payloads into (parent, child, stamp ns, transform).
///
/// The field layout is resolved once per channel; each payload is decoded
/// into the tree of the one before and its transforms into the items of
/// the one before (their strings reused), so a steady stream of transforms
/// decodes without allocating.
#[derive(Debug, Clone)]
pub struct TfDecoder {
    decoder: Decoder,
    /// The layout, or the first field it lacks (reported per message).
    layout: Result<TfLayout, &'static str>,
    /// The `transforms` field (also when an inner field is missing).
    transforms: Option<usize>,
    tree: Value,
    items: Vec<TfItem>,
    len: usize,
}

/// One transform of a message.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TfItem {
    /// `header.frame_id`.
    pub parent: String,
    /// `child_frame_id`.
    pub child: String,
    /// `header.stamp`, ns.
    pub stamp_ns: i64,
    /// The transform.
    pub tf: Transform,
}

impl Default for Transform {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// Field indices of a TFMessage's types.
#[derive(Debug, Clone, Copy)]
struct TfLayout {
    transforms: usize,
    header: usize,
    child: usize,
    transform: usize,
    stamp: usize,
    frame_id: usize,
    /// `sec` and `nanosec` (or ROS 1's `nsec`) of a stamp message; None for
    /// ROS 1's `time`.
    sec: Option<usize>,
    nsec: Option<usize>,
    translation: usize,
    rotation: usize,
    xyz: [Option<usize>; 3],
    xyzw: [Option<usize>; 4],
}

impl TfLayout {
    fn of(s: &Schema) -> Result<Self, &'static str> {
        use super::msg::schema::Elem;
        let msg =
            |ty: usize, name: &str, what: &'static str| -> Result<(usize, usize), &'static str> {
                let (i, f) = s.types[ty].field(name).ok_or(what)?;
                match f.elem {
                    Elem::Msg(m) => Ok((i, m)),
                    Elem::Prim(_) => Ok((i, usize::MAX)),
                }
            };
        let index = |ty: usize, name: &str| {
            (ty != usize::MAX)
                .then(|| s.types[ty].field(name).map(|(i, _)| i))
                .flatten()
        };
        let (transforms, tst) = msg(Schema::ROOT, "transforms", "transforms")?;
        if tst == usize::MAX {
            return Err("transforms");
        }
        let (header, ht) = msg(tst, "header", "header")?;
        if ht == usize::MAX {
            return Err("header");
        }
        let (stamp, stt) = msg(ht, "stamp", "header.stamp")?;
        let (frame_id, _) = msg(ht, "frame_id", "header.frame_id")?;
        let (child, _) = msg(tst, "child_frame_id", "child_frame_id")?;
        let (transform, tft) = msg(tst, "transform", "transform")?;
        if tft == usize::MAX {
            return Err("transform");
        }
        let (translation, trt) = msg(tft, "translation", "transform.translation")?;
        let (rotation, rot) = msg(tft, "rotation", "transform.rotation")?;
        Ok(Self {
            transforms,
            header,
            child,
            transform,
            stamp,
            frame_id,
            sec: index(stt, "sec"),
            nsec: index(stt, "nanosec").or_else(|| index(stt, "nsec")),
            translation,
            rotation,
            xyz: ["x", "y", "z"].map(|n| index(trt, n)),
            xyzw: ["x", "y", "z", "w"].map(|n| index(rot, n)),
        })
    }
}

impl TfDecoder {
    /// From the channel's definition text.
    pub fn new(
        type_name: &str,
        text: &str,
        wire: Wire,
    ) -> Result<Self, super::msg::schema::SchemaError> {
        let s = Schema::parse_dialect(type_name, text, wire.dialect())?;
        let need = Need::all(&s);
        let layout = TfLayout::of(&s);
        let transforms = match s.root().field("transforms") {
            Some((i, f)) if matches!(f.elem, super::msg::schema::Elem::Msg(_)) => Some(i),
            _ => None,
        };
        Ok(Self {
            decoder: Decoder::new(s, need, wire, 10_000),
            layout,
            transforms,
            tree: Value::Skipped,
            items: Vec::new(),
            len: 0,
        })
    }

    /// The transforms of one message (valid until the next call).
    pub fn decode(&mut self, payload: &[u8]) -> Result<&[TfItem], super::msg::decode::DecodeError> {
        self.decoder.decode_into(payload, &mut self.tree)?;
        let bad = |what: &str| super::msg::decode::DecodeError {
            offset: 0,
            field: what.to_string(),
            reason: "not a tf2_msgs/TFMessage field layout".into(),
        };
        fn msg(v: &Value) -> Option<&[Value]> {
            match v {
                Value::Msg(f) => Some(f.as_slice()),
                _ => None,
            }
        }
        let num = |f: &[Value], i: Option<usize>| i.and_then(|i| f.get(i)?.as_f64());
        let transforms = match &self.layout {
            Ok(l) => Some(l.transforms),
            Err(_) => self.transforms,
        };
        let items = match transforms.and_then(|t| msg(&self.tree)?.get(t)) {
            Some(Value::Array(items)) => items,
            _ => return Err(bad("transforms")),
        };
        self.len = 0;
        if items.is_empty() {
            return Ok(&[]);
        }
        // A layout without one of the inner fields fails on the first transform.
        let l = self.layout.map_err(bad)?;
        for it in items {
            let it = msg(it).ok_or_else(|| bad("header"))?;
            let h = it
                .get(l.header)
                .and_then(msg)
                .ok_or_else(|| bad("header"))?;
            let stamp_ns = match h.get(l.stamp) {
                Some(Value::Nanos(n)) => *n,
                Some(Value::Msg(st)) => {
                    (num(st, l.sec).unwrap_or(0.0) as i64) * 1_000_000_000
                        + num(st, l.nsec).unwrap_or(0.0) as i64
                }
                Some(_) => 0,
                None => return Err(bad("header.stamp")),
            };
            let Some(Value::Str(parent)) = h.get(l.frame_id) else {
                return Err(bad("header.frame_id"));
            };
            let Some(Value::Str(child)) = it.get(l.child) else {
                return Err(bad("child_frame_id"));
            };
            let tf = it
                .get(l.transform)
                .and_then(msg)
                .ok_or_else(|| bad("transform"))?;
            let tr = tf
                .get(l.translation)
                .and_then(msg)
                .ok_or_else(|| bad("transform.translation"))?;
            let ro = tf
                .get(l.rotation)
                .and_then(msg)
                .ok_or_else(|| bad("transform.rotation"))?;
            let t = l.xyz.map(|i| num(tr, i).unwrap_or(f64::NAN));
            let q = l.xyzw.map(|i| num(ro, i).unwrap_or(f64::NAN));
            if self.items.len() == self.len {
                self.items.push(TfItem::default());
            }
            let out = &mut self.items[self.len];
            out.parent.clear();
            out.parent.push_str(parent);
            out.child.clear();
            out.child.push_str(child);
            out.stamp_ns = stamp_ns;
            out.tf = Transform::new(t, q);
            self.len += 1;
        }
        Ok(&self.items[..self.len])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    /// Worked by hand: cell -> world rotated 90 degrees about z and moved
    /// (1, 2, 0); a point at (1, 0, 0) in cell is (1, 3, 0) in world.
    #[test]
    fn chains_and_inverts_by_hand() {
        let h = 0.5f64.sqrt();
        let mut b = Buffer::new(0);
        b.add(
            "world",
            "cell",
            0,
            Transform::new([1.0, 2.0, 0.0], [0.0, 0.0, h, h]),
            true,
        );
        b.add(
            "cell",
            "/body_a",
            0,
            Transform::new([1.0, 0.0, 0.5], [0.0, 0.0, 0.0, 1.0]),
            true,
        );
        let w = b.lookup("world", "cell", 0).expect("w");
        assert!(close(w.apply([1.0, 0.0, 0.0]), [1.0, 3.0, 0.0]));
        let p = b
            .lookup("world", "body_a", 0)
            .expect("chain")
            .apply([0.0; 3]);
        assert!(close(p, [1.0, 3.0, 0.5]), "{p:?}");
        let back = b.lookup("body_a", "world", 0).expect("inverse").apply(p);
        assert!(close(back, [0.0; 3]), "{back:?}");
        // Only the edges up to the common ancestor are used: a dynamic
        // edge above it with no sample near the time does not matter.
        b.add("map", "world", 10_000_000_000, Transform::IDENTITY, false);
        let p2 = b
            .lookup("world", "body_a", 0)
            .expect("below the stale edge")
            .apply([0.0; 3]);
        assert!(close(p2, p), "{p2:?}");
        assert!(
            b.lookup("map", "body_a", 0).is_err(),
            "through the stale edge"
        );
        let e = b.lookup("cell", "camera", 0).expect_err("unknown");
        assert!(e.to_string().contains("body_a, cell, map, world"), "{e}");
    }

    #[test]
    fn dynamic_transforms_interpolate_and_do_not_extrapolate_far() {
        let mut b = Buffer::new(50_000_000);
        b.add(
            "cell",
            "tracker",
            0,
            Transform::new([0.0; 3], [0.0, 0.0, 0.0, 1.0]),
            false,
        );
        let q90 = [0.0, 0.0, 0.5f64.sqrt(), 0.5f64.sqrt()];
        b.add(
            "cell",
            "tracker",
            1_000_000_000,
            Transform::new([2.0, 0.0, 0.0], q90),
            false,
        );
        let m = b.lookup("cell", "tracker", 500_000_000).expect("mid");
        assert!(close(m.t, [1.0, 0.0, 0.0]));
        // Half of 90 degrees about z: 45 degrees.
        let p = m.apply([1.0, 0.0, 0.0]);
        let r = 0.5f64.sqrt();
        assert!(close(p, [1.0 + r, r, 0.0]), "{p:?}");
        assert!(b.lookup("cell", "tracker", 1_040_000_000).is_ok());
        let e = b.lookup("cell", "tracker", 2_000_000_000).expect_err("far");
        assert!(matches!(e, TfError::Extrapolation { .. }), "{e}");
    }

    proptest::proptest! {
        #[test]
        fn inverse_undoes_apply(t in proptest::array::uniform3(-5.0f64..5.0), q in proptest::array::uniform4(-1.0f64..1.0), p in proptest::array::uniform3(-5.0f64..5.0)) {
            let tf = Transform::new(t, q);
            let back = tf.inverse().apply(tf.apply(p));
            proptest::prop_assert!(back.iter().zip(&p).all(|(a, b)| (a - b).abs() < 1e-9));
        }
    }
}

//! Message paths in the syntax Foxglove users write: `/topic.field.sub`,
//! `[i]` (negative from the end), `[a:b]` slices that include both ends
//! (`[:]` every element), and
//! `{field==value}` filters on a message (numbers, `"strings"`, `true` /
//! `false`). A path names where the worker's positions are; a relative path
//! (`.id`) names a field of each element the path's last slice yields (the
//! person id). Pure: parsing, checking against a [`Schema`], evaluating on a
//! decoded [`Value`].

use super::decode::{Need, Value};
use super::schema::{Arity, Elem, Prim, Schema};

/// One step of a path.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// `.name`.
    Field(String),
    /// `[i]`.
    Index(i64),
    /// `[a:b]`.
    Slice(Option<i64>, Option<i64>),
    /// `{a.b==value}`.
    Filter(Vec<String>, Literal),
}

/// The value of a filter.
#[derive(Debug, Clone, PartialEq)]
pub enum Literal {
    /// A number.
    Num(f64),
    /// A string.
    Str(String),
    /// A boolean.
    Bool(bool),
}

/// A parsed path: the topic and the steps into its messages.
#[derive(Debug, Clone, PartialEq)]
pub struct MessagePath {
    /// The topic, e.g. `/people`.
    pub topic: String,
    /// Steps into the message.
    pub steps: Vec<Step>,
}

/// A path that does not parse or does not fit its type.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("message path {path:?}: {message}")]
pub struct PathError {
    /// The path as written.
    pub path: String,
    /// What is wrong, with the place.
    pub message: String,
}

fn perr(path: &str, message: String) -> PathError {
    PathError {
        path: path.to_string(),
        message,
    }
}

impl std::fmt::Display for MessagePath {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Quoted when a plain topic could not hold it (what parse accepts).
        let plain = self
            .topic
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '/' | '_' | '~' | '-'));
        if plain {
            write!(f, "{}{}", self.topic, steps_text(&self.steps))
        } else {
            write!(f, "/\"{}\"{}", &self.topic[1..], steps_text(&self.steps))
        }
    }
}

/// The steps as written.
pub fn steps_text(steps: &[Step]) -> String {
    let mut s = String::new();
    for st in steps {
        match st {
            Step::Field(n) => {
                s.push('.');
                s.push_str(n);
            }
            Step::Index(i) => s.push_str(&format!("[{i}]")),
            Step::Slice(a, b) => s.push_str(&format!(
                "[{}:{}]",
                a.map(|v| v.to_string()).unwrap_or_default(),
                b.map(|v| v.to_string()).unwrap_or_default()
            )),
            Step::Filter(f, v) => s.push_str(&format!(
                "{{{}=={}}}",
                f.join("."),
                match v {
                    Literal::Num(x) => x.to_string(),
                    // As written: the parser takes everything between the
                    // outer quotes, without escapes.
                    Literal::Str(x) => format!("\"{x}\""),
                    Literal::Bool(b) => b.to_string(),
                }
            )),
        }
    }
    s
}

impl MessagePath {
    /// Parses `/topic.field[:]{id==3}.sub`.
    pub fn parse(text: &str) -> Result<Self, PathError> {
        let t = text.trim();
        if !t.starts_with('/') {
            return Err(perr(text, "must start with the topic, e.g. /people".into()));
        }
        // The topic: `/"quoted.topic"` or up to the first `.`, `[` or `{`.
        let (topic, rest) = if let Some(q) = t.strip_prefix("/\"") {
            let end = q
                .find('"')
                .ok_or_else(|| perr(text, "unclosed quoted topic".into()))?;
            (format!("/{}", &q[..end]), &q[end + 1..])
        } else {
            let end = t.find(['.', '[', '{']).unwrap_or(t.len());
            (t[..end].to_string(), &t[end..])
        };
        if topic.len() < 2 {
            return Err(perr(text, "empty topic name".into()));
        }
        if let Some(c) = topic
            .chars()
            .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '/' | '_' | '~' | '-')))
        {
            if !t.starts_with("/\"") {
                return Err(perr(
                    text,
                    format!("{c:?} in the topic name (quote it: /\"name\")"),
                ));
            }
        }
        Ok(Self {
            topic,
            steps: parse_steps(text, rest, t.len() - rest.len())?,
        })
    }
}

/// Parses a relative path (`.id`, `.header.frame_id`).
pub fn parse_relative(text: &str) -> Result<Vec<Step>, PathError> {
    let t = text.trim();
    if !t.starts_with('.') {
        return Err(perr(
            text,
            "a relative path starts with '.', e.g. .id".into(),
        ));
    }
    parse_steps(text, t, 0)
}

fn parse_steps(path: &str, s: &str, offset: usize) -> Result<Vec<Step>, PathError> {
    let b = s.as_bytes();
    let mut i = 0;
    let mut out = Vec::new();
    let at = |i: usize| offset + i + 1;
    let ident = |i: &mut usize| -> String {
        let start = *i;
        while *i < b.len() && (b[*i].is_ascii_alphanumeric() || b[*i] == b'_') {
            *i += 1;
        }
        s[start..*i].to_string()
    };
    while i < b.len() {
        match b[i] {
            b'.' => {
                i += 1;
                let name = ident(&mut i);
                if name.is_empty() {
                    return Err(perr(
                        path,
                        format!("a field name is missing at character {}", at(i)),
                    ));
                }
                out.push(Step::Field(name));
            }
            b'[' => {
                let end = s[i..]
                    .find(']')
                    .ok_or_else(|| perr(path, format!("unclosed '[' at character {}", at(i))))?;
                let inner = s[i + 1..i + end].trim();
                let num = |x: &str| -> Result<Option<i64>, PathError> {
                    let x = x.trim();
                    if x.is_empty() {
                        return Ok(None);
                    }
                    x.parse().map(Some).map_err(|_| {
                        perr(
                            path,
                            format!("{x:?} is not an index, at character {}", at(i)),
                        )
                    })
                };
                out.push(match inner.split_once(':') {
                    Some((a, z)) => Step::Slice(num(a)?, num(z)?),
                    None => Step::Index(num(inner)?.ok_or_else(|| {
                        perr(path, format!("an empty index at character {}", at(i)))
                    })?),
                });
                i += end + 1;
            }
            b'{' => {
                let end = s[i..]
                    .find('}')
                    .ok_or_else(|| perr(path, format!("unclosed '{{' at character {}", at(i))))?;
                let inner = &s[i + 1..i + end];
                let (lhs, rhs) = inner.split_once("==").ok_or_else(|| {
                    perr(
                        path,
                        format!("a filter is {{field==value}}, at character {}", at(i)),
                    )
                })?;
                let fields: Vec<String> = lhs
                    .trim()
                    .split('.')
                    .map(|f| f.trim().to_string())
                    .collect();
                if fields.iter().any(|f| {
                    f.is_empty() || !f.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
                }) {
                    return Err(perr(
                        path,
                        format!("{lhs:?} is not a field path, at character {}", at(i)),
                    ));
                }
                let r = rhs.trim();
                let lit = if let Some(q) = r
                    .strip_prefix('"')
                    .and_then(|x| x.strip_suffix('"'))
                    .or_else(|| r.strip_prefix('\'').and_then(|x| x.strip_suffix('\'')))
                {
                    Literal::Str(q.to_string())
                } else if r == "true" || r == "false" {
                    Literal::Bool(r == "true")
                } else {
                    Literal::Num(r.parse().ok().filter(|x: &f64| x.is_finite()).ok_or_else(|| {
                        perr(
                            path,
                            format!(
                                "{r:?} is not a (finite) number, \"string\" or boolean, at character {}",
                                at(i)
                            ),
                        )
                    })?)
                };
                out.push(Step::Filter(fields, lit));
                i += end + 1;
            }
            c => {
                return Err(perr(
                    path,
                    format!("unexpected {:?} at character {}", c as char, at(i)),
                ))
            }
        }
    }
    Ok(out)
}

/// Where a walk through the types stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum At {
    /// On one element.
    One(Elem),
    /// On an array of elements, not yet indexed.
    Many(Elem),
}

/// A step checked against the schema (field names resolved to indices).
#[derive(Debug, Clone, PartialEq)]
enum CStep {
    Field(usize),
    Index(i64),
    Slice(Option<i64>, Option<i64>),
    Filter(Vec<usize>, Literal),
}

/// What a path must end on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Want {
    /// A position.
    Position,
    /// A person id (integer or string).
    Id,
    /// A position or any primitive (export).
    Any,
}

/// What a checked path ends on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Leaf {
    /// A primitive (export): a number, string or boolean.
    Scalar,
    /// A message with numeric `x` and `y` (and maybe `z`) fields.
    Point {
        /// Field index of x.
        x: usize,
        /// Field index of y.
        y: usize,
        /// Field index of z.
        z: Option<usize>,
    },
    /// A numeric array (`float32[3] position`): elements 0, 1 (and 2).
    Vector,
    /// An integer.
    Integer,
    /// A string.
    Text,
}

/// A path checked against a schema.
#[derive(Debug, Clone, PartialEq)]
pub struct Checked {
    steps: Vec<CStep>,
    /// What it ends on.
    pub leaf: Leaf,
    /// The element type of its last slice (or the root), where relative
    /// paths start.
    pub anchor: Elem,
    /// Whether it can yield several values per message.
    pub many: bool,
}

fn type_name(s: &Schema, e: Elem) -> String {
    match e {
        Elem::Msg(m) => s.types[m].name.clone(),
        Elem::Prim(p) => p.name().to_string(),
    }
}

/// Checks `steps` from `start` against the schema, marking the fields they
/// read in `need`; `want` says what the end must be (positions, or an id).
pub fn check(
    s: &Schema,
    path: &str,
    steps: &[Step],
    start: Elem,
    want: Want,
    need: &mut Need,
) -> Result<Checked, PathError> {
    let want_position = want != Want::Id;
    let mut at = At::One(start);
    let mut anchor = start;
    let mut many = false;
    let mut out = Vec::with_capacity(steps.len());
    for (k, st) in steps.iter().enumerate() {
        let so_far = steps_text(&steps[..k]);
        let so_far = if so_far.is_empty() {
            "the message".to_string()
        } else {
            so_far
        };
        match (st, at) {
            (Step::Field(name), At::One(Elem::Msg(t))) => {
                let def = &s.types[t];
                let (i, f) = def.field(name).ok_or_else(|| {
                    perr(
                        path,
                        format!(
                            "{so_far} is a {} with fields {}; it has no field {name:?}",
                            def.name,
                            def.field_names()
                        ),
                    )
                })?;
                need.mark(t, i);
                out.push(CStep::Field(i));
                at = match f.arity {
                    Arity::One => At::One(f.elem),
                    _ => At::Many(f.elem),
                };
            }
            (Step::Field(name), At::Many(e)) => {
                return Err(perr(
                    path,
                    format!(
                        "{so_far} is an array of {}: index it ([0], [:]) before .{name}",
                        type_name(s, e)
                    ),
                ));
            }
            (Step::Field(name), At::One(Elem::Prim(p))) => {
                return Err(perr(
                    path,
                    format!("{so_far} is a {}, which has no field {name:?}", p.name()),
                ));
            }
            (Step::Index(i), At::Many(e)) => {
                out.push(CStep::Index(*i));
                at = At::One(e);
            }
            (Step::Slice(a, b), At::Many(e)) => {
                out.push(CStep::Slice(*a, *b));
                at = At::One(e);
                anchor = e;
                many = true;
            }
            (Step::Index(_) | Step::Slice(..), At::One(e)) => {
                return Err(perr(
                    path,
                    format!("{so_far} is a {}, not an array", type_name(s, e)),
                ));
            }
            (Step::Filter(fields, lit), At::One(Elem::Msg(t))) => {
                let mut ty = t;
                let mut ix = Vec::new();
                for (j, name) in fields.iter().enumerate() {
                    let def = &s.types[ty];
                    let (i, f) = def.field(name).ok_or_else(|| {
                        perr(
                            path,
                            format!(
                                "filter: {} has fields {}; it has no field {name:?}",
                                def.name,
                                def.field_names()
                            ),
                        )
                    })?;
                    need.mark(ty, i);
                    ix.push(i);
                    let last = j + 1 == fields.len();
                    match (f.elem, f.arity, last) {
                        (Elem::Msg(m), Arity::One, false) => ty = m,
                        (Elem::Prim(p), Arity::One, true) => {
                            let ok = match lit {
                                Literal::Num(_) => p.is_numeric(),
                                Literal::Str(_) => p == Prim::String,
                                Literal::Bool(_) => p == Prim::Bool,
                            };
                            if !ok {
                                return Err(perr(
                                    path,
                                    format!(
                                        "filter: {name} is a {}, which cannot equal {lit:?}",
                                        p.name()
                                    ),
                                ));
                            }
                        }
                        _ => {
                            return Err(perr(
                                path,
                                format!(
                                    "filter: {} must lead to one primitive field",
                                    fields.join(".")
                                ),
                            ));
                        }
                    }
                }
                out.push(CStep::Filter(ix, lit.clone()));
            }
            (Step::Filter(..), _) => {
                return Err(perr(
                    path,
                    format!(
                        "{so_far}: a filter applies to a message (after [:] for array elements)"
                    ),
                ));
            }
        }
    }
    let end = || {
        let e = steps_text(steps);
        if e.is_empty() {
            "the message".to_string()
        } else {
            e
        }
    };
    let leaf = match at {
        At::One(Elem::Msg(t)) if want_position => {
            let def = &s.types[t];
            let num = |n: &str| {
                def.field(n).filter(|(_, f)| {
                    f.arity == Arity::One && matches!(f.elem, Elem::Prim(p) if p.is_numeric())
                })
            };
            match (num("x"), num("y")) {
                (Some((x, _)), Some((y, _))) => {
                    let z = num("z").map(|(i, _)| i);
                    for i in [Some(x), Some(y), z].into_iter().flatten() {
                        need.mark(t, i);
                    }
                    Leaf::Point { x, y, z }
                }
                _ => {
                    let hint = ["position", "pos", "point", "pose"]
                        .iter()
                        .find(|n| def.field(n).is_some())
                        .map(|n| format!(" (try {}.{n})", end()))
                        .unwrap_or_default();
                    return Err(perr(
                        path,
                        format!(
                            "{} is a {} with fields {}, not a position (numeric x and y){hint}",
                            end(),
                            def.name,
                            def.field_names()
                        ),
                    ));
                }
            }
        }
        At::Many(Elem::Prim(p)) if want_position && p.is_numeric() => Leaf::Vector,
        At::One(Elem::Prim(_)) if want == Want::Any => Leaf::Scalar,
        At::One(Elem::Prim(p)) if !want_position && p.is_integer() => Leaf::Integer,
        At::One(Elem::Prim(Prim::String)) if !want_position => Leaf::Text,
        At::One(e) | At::Many(e) => {
            let what = if matches!(at, At::Many(_)) {
                "an array of "
            } else {
                "a "
            };
            let need_what = if want_position {
                "a position (a message with numeric x and y, or a numeric array)"
            } else {
                "a person id (an integer or a string)"
            };
            return Err(perr(
                path,
                format!("{} is {what}{}, not {need_what}", end(), type_name(s, e)),
            ));
        }
    };
    Ok(Checked {
        steps: out,
        leaf,
        anchor,
        many,
    })
}

/// A person id as read from a message.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum PersonId {
    /// An integer id (after the divisor).
    Int(i64),
    /// A string id.
    Text(String),
}

impl std::fmt::Display for PersonId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Int(i) => write!(f, "{i}"),
            Self::Text(s) => f.write_str(s),
        }
    }
}

fn matches(v: &Value, lit: &Literal) -> bool {
    match (v, lit) {
        (Value::Str(a), Literal::Str(b)) => a == b,
        (Value::Bool(a), Literal::Bool(b)) => a == b,
        (v, Literal::Num(b)) => v.as_f64() == Some(*b),
        _ => false,
    }
}

impl Checked {
    /// Every value the path reaches in `v`, each with its anchor (the
    /// element of the last slice, or `v`).
    pub fn eval<'v>(&self, v: &'v Value, out: &mut Vec<(&'v Value, &'v Value)>) {
        self.for_each(v, &mut |x, anchor| out.push((x, anchor)));
    }

    /// Calls `f` with every value the path reaches in `v` and its anchor,
    /// in order, without collecting them.
    pub fn for_each<'v>(&self, v: &'v Value, f: &mut impl FnMut(&'v Value, &'v Value)) {
        walk(&self.steps, v, v, f);
    }

    /// The first value the path reaches in `v`.
    pub fn first<'v>(&self, v: &'v Value) -> Option<&'v Value> {
        let mut first = None;
        self.for_each(v, &mut |x, _| {
            first.get_or_insert(x);
        });
        first
    }

    /// A position from a value this path reached.
    pub fn position(&self, v: &Value) -> Option<[f64; 3]> {
        match (self.leaf, v) {
            (Leaf::Point { x, y, z }, Value::Msg(f)) => Some([
                f.get(x)?.as_f64()?,
                f.get(y)?.as_f64()?,
                z.and_then(|z| f.get(z)?.as_f64()).unwrap_or(0.0),
            ]),
            (Leaf::Vector, Value::Array(a)) => Some([
                a.first()?.as_f64()?,
                a.get(1)?.as_f64()?,
                a.get(2).and_then(Value::as_f64).unwrap_or(0.0),
            ]),
            _ => None,
        }
    }

    /// A person id from a value this (relative) path reached.
    pub fn person_id(&self, v: &Value, divisor: Option<i64>) -> Option<PersonId> {
        let d = divisor.unwrap_or(1).max(1);
        match v {
            Value::Int(i) => Some(PersonId::Int(i.div_euclid(d))),
            Value::UInt(u) => Some(PersonId::Int((*u as i64).div_euclid(d))),
            Value::Str(s) => Some(PersonId::Text(s.clone())),
            _ => None,
        }
    }
}

fn walk<'v>(
    steps: &[CStep],
    v: &'v Value,
    anchor: &'v Value,
    out: &mut impl FnMut(&'v Value, &'v Value),
) {
    let Some((st, rest)) = steps.split_first() else {
        out(v, anchor);
        return;
    };
    match (st, v) {
        (CStep::Field(i), Value::Msg(f)) => {
            if let Some(x) = f.get(*i) {
                walk(rest, x, anchor, out);
            }
        }
        (CStep::Index(i), Value::Array(a)) => {
            let ix = if *i < 0 { a.len() as i64 + i } else { *i };
            if let Some(x) = usize::try_from(ix).ok().and_then(|ix| a.get(ix)) {
                walk(rest, x, anchor, out);
            }
        }
        (CStep::Slice(s, e), Value::Array(a)) => {
            // Foxglove's slices include their end: [1:3] is elements 1, 2, 3.
            let n = a.len() as i64;
            let at = |x: i64| if x < 0 { n + x } else { x };
            let lo = s.map_or(0, at).max(0);
            let hi = e.map_or(n - 1, at).min(n - 1);
            let range = if lo > hi || n == 0 {
                0..0
            } else {
                lo as usize..hi as usize + 1
            };
            for x in &a[range] {
                walk(rest, x, x, out);
            }
        }
        (CStep::Filter(ix, lit), Value::Msg(_)) => {
            let mut cur = v;
            for i in ix {
                match cur {
                    Value::Msg(f) => match f.get(*i) {
                        Some(x) => cur = x,
                        None => return,
                    },
                    _ => return,
                }
            }
            if matches(cur, lit) {
                walk(rest, v, anchor, out);
            }
        }
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::msg::decode::{Decoder, Wire};

    const PEOPLE: &str = "std_msgs/Header header\npeople_msgs/Person[] people\n\
===\nMSG: people_msgs/Person\nstring name\ngeometry_msgs/Point position\nfloat64 reliability\n\
===\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n";

    #[test]
    fn parses_foxglove_paths() {
        let p = MessagePath::parse("/people.people[:]{name==\"bob\"}.position").expect("parses");
        assert_eq!(p.topic, "/people");
        assert_eq!(
            p.steps,
            vec![
                Step::Field("people".into()),
                Step::Slice(None, None),
                Step::Filter(vec!["name".into()], Literal::Str("bob".into())),
                Step::Field("position".into()),
            ]
        );
        assert_eq!(p.to_string(), "/people.people[:]{name==\"bob\"}.position");
        let p = MessagePath::parse("/a/b.c[-1].d[1:3]{x.y==2.5}").expect("parses");
        assert_eq!(p.topic, "/a/b");
        assert_eq!(p.steps[1], Step::Index(-1));
        assert_eq!(p.steps[3], Step::Slice(Some(1), Some(3)));
        assert_eq!(
            p.steps[4],
            Step::Filter(vec!["x".into(), "y".into()], Literal::Num(2.5))
        );
        assert_eq!(
            MessagePath::parse("/\"odd.topic\".x")
                .expect("quoted")
                .topic,
            "/odd.topic"
        );
        for bad in [
            "people.x", "/p.", "/p[", "/p[a]", "/p{x=1}", "/p{x==}", "/p..x", "/p x",
        ] {
            assert!(MessagePath::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(
            parse_relative(".id").expect("rel"),
            vec![Step::Field("id".into())]
        );
        assert!(parse_relative("id").is_err());
    }

    fn people_value() -> (Schema, Value) {
        let s = Schema::parse("people_msgs/msg/People", PEOPLE).expect("schema");
        let person = |n: &str, x: f64| {
            Value::Msg(vec![
                Value::Str(n.into()),
                Value::Msg(vec![
                    Value::Float(x),
                    Value::Float(2.0 * x),
                    Value::Float(0.0),
                ]),
                Value::Float(1.0),
            ])
        };
        let v = Value::Msg(vec![
            Value::Skipped,
            Value::Array(vec![
                person("alice", 1.0),
                person("bob", 2.0),
                person("carol", 3.0),
            ]),
        ]);
        (s, v)
    }

    #[test]
    fn checks_and_evaluates_with_person_ids() {
        let (s, v) = people_value();
        let mut need = Need::none(&s);
        let p = MessagePath::parse("/people.people[:].position").expect("p");
        let c = check(
            &s,
            "p",
            &p.steps,
            Elem::Msg(Schema::ROOT),
            Want::Position,
            &mut need,
        )
        .expect("checks");
        assert!(c.many);
        let id = check(
            &s,
            ".name",
            &parse_relative(".name").expect("r"),
            c.anchor,
            Want::Id,
            &mut need,
        )
        .expect("id checks");
        let mut hits = Vec::new();
        c.eval(&v, &mut hits);
        let got: Vec<(String, [f64; 3])> = hits
            .iter()
            .map(|(pos, anchor)| {
                let mut ids = Vec::new();
                id.eval(anchor, &mut ids);
                (
                    id.person_id(ids[0].0, None).expect("id").to_string(),
                    c.position(pos).expect("pos"),
                )
            })
            .collect();
        assert_eq!(got[1], ("bob".into(), [2.0, 4.0, 0.0]));
        assert_eq!(got.len(), 3);
        // A filter and an index.
        for (path, want) in [
            ("/people.people[:]{name==\"carol\"}.position", vec![3.0]),
            ("/people.people[-1].position", vec![3.0]),
            // Slices include their end, as in Foxglove.
            ("/people.people[0:1].position", vec![1.0, 2.0]),
            ("/people.people[1:1].position", vec![2.0]),
            ("/people.people[-2:-1].position", vec![2.0, 3.0]),
            ("/people.people[:].position", vec![1.0, 2.0, 3.0]),
            ("/people.people[5:].position", vec![]),
            ("/people.people[2:0].position", vec![]),
        ] {
            let p = MessagePath::parse(path).expect("p");
            let c = check(&s, path, &p.steps, Elem::Msg(0), Want::Position, &mut need).expect(path);
            let mut hits = Vec::new();
            c.eval(&v, &mut hits);
            let xs: Vec<f64> = hits
                .iter()
                .map(|(p, _)| c.position(p).expect("pos")[0])
                .collect();
            assert_eq!(xs, want, "{path}");
        }
        // Integer ids with a divisor: 205 / 100 = body 2.
        assert_eq!(
            id.person_id(&Value::Int(205), Some(100)),
            Some(PersonId::Int(2))
        );
    }

    #[test]
    fn errors_name_the_type_and_its_fields() {
        let (s, _) = people_value();
        let mut need = Need::none(&s);
        let e = |path: &str, pos: bool| {
            let steps = if path.starts_with('/') {
                MessagePath::parse(path).expect("parses").steps
            } else {
                parse_relative(path).expect("parses")
            };
            check(
                &s,
                path,
                &steps,
                Elem::Msg(0),
                if pos { Want::Position } else { Want::Id },
                &mut need.clone(),
            )
            .expect_err(path)
            .to_string()
        };
        let m = e("/people.persons[:].position", true);
        assert!(
            m.contains("fields header, people") && m.contains("\"persons\""),
            "{m}"
        );
        let m = e("/people.people.position", true);
        assert!(m.contains("array of people_msgs/Person"), "{m}");
        let m = e("/people.people[:]", true);
        assert!(
            m.contains("not a position") && m.contains("try .people[:].position"),
            "{m}"
        );
        let m = e("/people.people[:].name", true);
        assert!(m.contains("is a string, not a position"), "{m}");
        let m = e(".header", false);
        assert!(m.contains("not a person id"), "{m}");
        let m = e("/people.people[:]{name==3}.position", true);
        assert!(m.contains("cannot equal"), "{m}");
        // The decoder then reads only what the checked paths need.
        let p = MessagePath::parse("/people.people[:].position").expect("p");
        check(&s, "p", &p.steps, Elem::Msg(0), Want::Position, &mut need).expect("ok");
        assert_eq!(need.0[0], vec![false, true]);
        let d = Decoder::new(s.clone(), need, Wire::Cdr, 100);
        assert!(d.decode(&[0, 1, 0, 0]).is_err());
    }
}

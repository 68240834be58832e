//! Message definitions as recordings carry them: the `ros2msg` text of an
//! MCAP schema or a rosbag2 `message_definitions` entry, and the ROS 1
//! `message_definition` of a bag connection. Both are the root type's
//! fields followed by each dependency after a line of `=` and a
//! `MSG: pkg/Type` line. Pure: text in, a [`Schema`] out.
//!
//! Field lines are `TYPE NAME` (ROS 2 may add a default value after the
//! name, ignored); `TYPE NAME=VALUE` is a constant and ignored; `#` starts
//! a comment. Types: the primitives, `string` and `wstring` (with an
//! optional `<=N` bound), ROS 1 `time` and `duration`, and message types
//! (`pkg/Type`, `pkg/msg/Type`, or a bare `Type` of the enclosing package;
//! `Header` is `std_msgs/Header`). Arrays: `T[]`, `T[N]` and `T[<=N]`.
//! `builtin_interfaces/Time`, `builtin_interfaces/Duration` and
//! `std_msgs/Header` are known when the text omits them.

/// A primitive field type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Prim {
    /// `bool`, one byte.
    Bool,
    /// `int8`, and ROS 1 `byte` (signed there).
    I8,
    /// `uint8`, `char`, and ROS 2 `byte` (an unsigned octet there).
    U8,
    /// `int16`.
    I16,
    /// `uint16`.
    U16,
    /// `int32`.
    I32,
    /// `uint32`.
    U32,
    /// `int64`.
    I64,
    /// `uint64`.
    U64,
    /// `float32`.
    F32,
    /// `float64`.
    F64,
    /// `string` (UTF-8).
    String,
    /// `wstring` (UTF-16 code units in CDR).
    WString,
    /// ROS 1 `time`: uint32 sec, uint32 nsec.
    Time,
    /// ROS 1 `duration`: int32 sec, int32 nsec.
    Duration,
}

/// Which ROS the definition text is from: the two disagree on `byte`
/// (ROS 1: a signed `int8`, deprecated alias; ROS 2: an unsigned octet).
/// `char` is an unsigned octet in both.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Dialect {
    /// `ros2msg` (MCAP, rosbag2).
    #[default]
    Ros2,
    /// `ros1msg` (ROS 1 bags).
    Ros1,
}

impl Prim {
    fn parse(name: &str, dialect: Dialect) -> Option<Self> {
        Some(match name {
            "bool" => Self::Bool,
            "int8" => Self::I8,
            "byte" if dialect == Dialect::Ros1 => Self::I8,
            "byte" | "char" | "uint8" => Self::U8,
            "int16" => Self::I16,
            "uint16" => Self::U16,
            "int32" => Self::I32,
            "uint32" => Self::U32,
            "int64" => Self::I64,
            "uint64" => Self::U64,
            "float32" => Self::F32,
            "float64" => Self::F64,
            "string" => Self::String,
            "wstring" => Self::WString,
            "time" => Self::Time,
            "duration" => Self::Duration,
            _ => return None,
        })
    }

    /// Bytes of a fixed-size primitive (None for strings).
    pub fn size(self) -> Option<usize> {
        Some(match self {
            Self::Bool | Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 | Self::Time | Self::Duration => 8,
            Self::String | Self::WString => return None,
        })
    }

    /// Whether values are numbers (integer or float).
    pub fn is_numeric(self) -> bool {
        !matches!(
            self,
            Self::String | Self::WString | Self::Bool | Self::Time | Self::Duration
        )
    }

    /// Whether values are integers.
    pub fn is_integer(self) -> bool {
        self.is_numeric() && !matches!(self, Self::F32 | Self::F64)
    }

    /// The name as written in definitions.
    pub fn name(self) -> &'static str {
        match self {
            Self::Bool => "bool",
            Self::I8 => "int8",
            Self::U8 => "uint8",
            Self::I16 => "int16",
            Self::U16 => "uint16",
            Self::I32 => "int32",
            Self::U32 => "uint32",
            Self::I64 => "int64",
            Self::U64 => "uint64",
            Self::F32 => "float32",
            Self::F64 => "float64",
            Self::String => "string",
            Self::WString => "wstring",
            Self::Time => "time",
            Self::Duration => "duration",
        }
    }
}

/// What one element of a field is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Elem {
    /// A primitive.
    Prim(Prim),
    /// A message: index into [`Schema::types`].
    Msg(usize),
}

/// How many elements a field has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Arity {
    /// One.
    One,
    /// A fixed-size array `T[N]`.
    Fixed(usize),
    /// A sequence `T[]` (bound `T[<=N]`).
    Seq(Option<usize>),
}

/// A field of a message type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    /// Field name.
    pub name: String,
    /// Element type.
    pub elem: Elem,
    /// Array kind.
    pub arity: Arity,
}

/// A message type.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgDef {
    /// Full name, `pkg/Type`.
    pub name: String,
    /// Fields in wire order.
    pub fields: Vec<Field>,
}

impl MsgDef {
    /// The field called `name`.
    pub fn field(&self, name: &str) -> Option<(usize, &Field)> {
        self.fields.iter().enumerate().find(|(_, f)| f.name == name)
    }

    /// `a, b, c`: the field names (for error messages).
    pub fn field_names(&self) -> String {
        let v: Vec<&str> = self.fields.iter().map(|f| f.name.as_str()).collect();
        if v.is_empty() {
            "(no fields)".into()
        } else {
            v.join(", ")
        }
    }
}

/// A root type and every type it uses.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schema {
    /// Types; the root is [`Schema::ROOT`].
    pub types: Vec<MsgDef>,
}

/// A definition that does not parse, with its place in the text.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("message definition of {type_name}, line {line}: {message}")]
pub struct SchemaError {
    /// The type whose definition failed.
    pub type_name: String,
    /// 1-based line in the definition text (0: the text as a whole).
    pub line: usize,
    /// What is wrong.
    pub message: String,
}

/// Definitions known when a text omits them.
const BUILTIN: &str = "\
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: builtin_interfaces/Duration
int32 sec
uint32 nanosec
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
";

/// `pkg/msg/Type` -> `pkg/Type`.
pub fn normalize(name: &str) -> String {
    let parts: Vec<&str> = name.split('/').collect();
    match parts.as_slice() {
        [pkg, "msg", t] => format!("{pkg}/{t}"),
        _ => name.to_string(),
    }
}

/// One section of the text before resolution.
struct Raw {
    name: String,
    /// (line number, element type name, arity, field name).
    fields: Vec<(usize, String, Arity, String)>,
}

impl Schema {
    /// The root type's index.
    pub const ROOT: usize = 0;

    /// The root type.
    pub fn root(&self) -> &MsgDef {
        &self.types[Self::ROOT]
    }

    /// Parses the ROS 2 definition `text` of the type `type_name`.
    pub fn parse(type_name: &str, text: &str) -> Result<Self, SchemaError> {
        Self::parse_dialect(type_name, text, Dialect::Ros2)
    }

    /// Parses the definition `text` of the type `type_name`, written for `dialect`.
    pub fn parse_dialect(
        type_name: &str,
        text: &str,
        dialect: Dialect,
    ) -> Result<Self, SchemaError> {
        let root_name = normalize(type_name.trim());
        let err = |line: usize, message: String| SchemaError {
            type_name: root_name.clone(),
            line,
            message,
        };
        if text.trim().is_empty() {
            return Err(err(0, "the recording carries no definition text".into()));
        }
        let mut raws = sections(text, Some(&root_name)).map_err(|(n, m)| err(n, m))?;
        let builtin = sections(BUILTIN, None).map_err(|(n, m)| err(n, m))?;
        // The text's types first (the root at 0), then builtins it omits.
        for b in builtin {
            if !raws.iter().any(|r| r.name == b.name) {
                raws.push(b);
            }
        }
        let names: Vec<String> = raws.iter().map(|r| r.name.clone()).collect();
        let mut types = Vec::with_capacity(raws.len());
        for r in &raws {
            let pkg = r.name.split('/').next().unwrap_or("");
            let mut fields = Vec::with_capacity(r.fields.len());
            for (line, ty, arity, name) in &r.fields {
                let elem = match Prim::parse(ty, dialect) {
                    Some(p) => Elem::Prim(p),
                    None => {
                        let full = if ty == "Header" {
                            "std_msgs/Header".to_string()
                        } else if ty.contains('/') {
                            normalize(ty)
                        } else {
                            format!("{pkg}/{ty}")
                        };
                        let ix = names.iter().position(|n| *n == full).ok_or_else(|| {
                            err(
                                *line,
                                format!(
                                    "field {name:?} of {}: type {ty} ({full}) is not defined in the text",
                                    r.name
                                ),
                            )
                        })?;
                        Elem::Msg(ix)
                    }
                };
                fields.push(Field {
                    name: name.clone(),
                    elem,
                    arity: *arity,
                });
            }
            types.push(MsgDef {
                name: r.name.clone(),
                fields,
            });
        }
        let s = Self { types };
        s.check_acyclic().map_err(|m| err(0, m))?;
        Ok(s)
    }

    /// A type may not contain itself (the wire format would be infinite).
    fn check_acyclic(&self) -> Result<(), String> {
        fn visit(s: &Schema, t: usize, stack: &mut Vec<usize>) -> Result<(), String> {
            if stack.contains(&t) {
                return Err(format!("type {} contains itself", s.types[t].name));
            }
            stack.push(t);
            for f in &s.types[t].fields {
                if let Elem::Msg(m) = f.elem {
                    visit(s, m, stack)?;
                }
            }
            stack.pop();
            Ok(())
        }
        visit(self, Self::ROOT, &mut Vec::new())
    }
}

/// The sections of a definition text; the first is `root` (None: the text
/// starts with a separator). Errors are (line, message).
fn sections(text: &str, root: Option<&str>) -> Result<Vec<Raw>, (usize, String)> {
    let mut out = Vec::new();
    let mut cur = root.map(|r| Raw {
        name: r.to_string(),
        fields: Vec::new(),
    });
    for (i, line) in text.lines().enumerate() {
        let n = i + 1;
        let t = line.trim();
        if t.len() >= 3 && t.chars().all(|c| c == '=') {
            out.extend(cur.take());
            continue;
        }
        if let Some(rest) = t.strip_prefix("MSG:") {
            out.extend(cur.take());
            cur = Some(Raw {
                name: normalize(rest.trim()),
                fields: Vec::new(),
            });
            continue;
        }
        if let Some((ty, arity, name)) = parse_line(t).map_err(|m| (n, m))? {
            let Some(c) = cur.as_mut() else {
                return Err((
                    n,
                    "a field before the section's `MSG: pkg/Type` line".into(),
                ));
            };
            c.fields.push((n, ty, arity, name));
        }
    }
    out.extend(cur);
    Ok(out)
}

/// The message types the fields of one definition (no `MSG:` sections) use,
/// as written (`Header`, `Point`, `geometry_msgs/Point`).
pub fn used_types(text: &str) -> Vec<String> {
    text.lines()
        .filter_map(|l| parse_line(l.trim()).ok().flatten())
        .map(|(ty, _, _)| ty)
        .filter(|ty| Prim::parse(ty, Dialect::Ros2).is_none())
        .collect()
}

/// A field line: Some((type, arity, name)); None for blanks, comments and constants.
fn parse_line(line: &str) -> Result<Option<(String, Arity, String)>, String> {
    let code = line.split('#').next().unwrap_or("").trim();
    if code.is_empty() {
        return Ok(None);
    }
    let mut it = code.split_whitespace();
    let ty = it.next().unwrap_or("");
    let rest: String = it.collect::<Vec<_>>().join(" ");
    // `TYPE NAME=VALUE` (or `TYPE NAME = VALUE`): a constant.
    let name = rest.split_whitespace().next().unwrap_or("");
    if name.contains('=') || rest[name.len()..].trim_start().starts_with('=') {
        return Ok(None);
    }
    if name.is_empty() {
        return Err(format!("{code:?}: a field needs a type and a name"));
    }
    if !name.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        return Err(format!("{code:?}: {name:?} is not a field name"));
    }
    let (base, arity) = match ty.find('[') {
        None => (ty, Arity::One),
        Some(i) => {
            let inner = ty[i + 1..]
                .strip_suffix(']')
                .ok_or_else(|| format!("{code:?}: unclosed array bracket"))?;
            let arity = if inner.is_empty() {
                Arity::Seq(None)
            } else if let Some(b) = inner.strip_prefix("<=") {
                Arity::Seq(Some(
                    b.parse()
                        .map_err(|_| format!("{code:?}: bad sequence bound {b:?}"))?,
                ))
            } else {
                Arity::Fixed(
                    inner
                        .parse()
                        .map_err(|_| format!("{code:?}: bad array size {inner:?}"))?,
                )
            };
            (&ty[..i], arity)
        }
    };
    // `string<=N`: the bound is not needed to decode.
    let base = base.split("<=").next().unwrap_or(base);
    if base.is_empty()
        || !base
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/')
    {
        return Err(format!("{code:?}: {base:?} is not a type name"));
    }
    Ok(Some((base.to_string(), arity, name.to_string())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_stamped_with_its_dependencies() {
        let s = Schema::parse(
            "geometry_msgs/msg/PointStamped",
            crate::io::cdr::schema::POINT_STAMPED,
        )
        .expect("parses");
        assert_eq!(s.root().name, "geometry_msgs/PointStamped");
        assert_eq!(s.root().field_names(), "header, point");
        let Elem::Msg(h) = s.root().fields[0].elem else {
            panic!("header is a message")
        };
        assert_eq!(s.types[h].name, "std_msgs/Header");
        let Elem::Msg(p) = s.root().fields[1].elem else {
            panic!("point is a message")
        };
        assert_eq!(s.types[p].field_names(), "x, y, z");
    }

    #[test]
    fn arrays_bounds_constants_defaults_and_comments() {
        let text = "# a comment\nuint8 A=1\nuint8 B = 2\nstring C=\"x#y\"\nint32[] a\nfloat64[9] b # trailing\nstring<=10 c\nstring<=5[<=3] d\nint32 e 7\nPoint p\nHeader h\n\
================================================================================\nMSG: pkg/Point\nfloat64 x\nfloat64 y\n";
        let s = Schema::parse("pkg/msg/T", text).expect("parses");
        let f = &s.root().fields;
        assert_eq!(s.root().field_names(), "a, b, c, d, e, p, h");
        assert_eq!(f[0].arity, Arity::Seq(None));
        assert_eq!(f[1].arity, Arity::Fixed(9));
        assert_eq!(f[2].elem, Elem::Prim(Prim::String));
        assert_eq!(f[3].arity, Arity::Seq(Some(3)));
        assert_eq!(f[4].elem, Elem::Prim(Prim::I32));
        let Elem::Msg(p) = f[5].elem else { panic!() };
        assert_eq!(s.types[p].name, "pkg/Point");
        // Header is known without its text.
        let Elem::Msg(h) = f[6].elem else { panic!() };
        assert_eq!(s.types[h].name, "std_msgs/Header");
    }

    #[test]
    fn errors_name_the_line() {
        let e = Schema::parse("p/T", "int32 a\nfloat64[x] b\n").expect_err("bad size");
        assert_eq!(e.line, 2, "{e}");
        assert!(e.to_string().contains("p/T, line 2"), "{e}");
        let e = Schema::parse("p/T", "int32 a\nMissing m\n").expect_err("undefined");
        assert!(e.to_string().contains("p/Missing"), "{e}");
        let e = Schema::parse("p/T", "int32\n").expect_err("no name");
        assert_eq!(e.line, 1);
        let e = Schema::parse("p/T", "  \n").expect_err("empty");
        assert_eq!(e.line, 0);
        let cyc = "p/T t\n===\nMSG: p/T\nint32 a\n";
        assert!(Schema::parse("p/U", cyc).is_ok());
        let e = Schema::parse("p/T", "T t\n").expect_err("self");
        assert!(e.to_string().contains("contains itself"), "{e}");
    }
}

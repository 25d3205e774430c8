//! ROS 2 message definitions in the `.msg` language, as an MCAP `ros2msg`
//! schema carries them: the top-level type's text, then each type it depends
//! on in a section that opens with a line of `=` and a `MSG: pkg/Name` line.
//!
//! This module only reads the text into type definitions and resolves type
//! names the way ROS 2 does; turning them into a CDR decode plan is
//! `cdr`'s business. Constants and default values are read past, since
//! neither is part of a serialised message.

use std::collections::HashMap;
use std::fmt;
use std::sync::LazyLock;

/// A schema that does not parse, with the line (1-based, counted over the
/// whole schema text) where it goes wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("ros2msg schema `{schema}`, line {line}: {msg}")]
pub struct SchemaError {
    pub schema: String,
    pub line: usize,
    pub msg: String,
}

/// The fixed-size primitive types of the `.msg` language.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Primitive {
    Bool,
    /// An opaque octet (IDL `octet`), unsigned.
    Byte,
    /// ROS 2 maps `char` to IDL `uint8`.
    Char,
    Int8,
    UInt8,
    Int16,
    UInt16,
    Int32,
    UInt32,
    Int64,
    UInt64,
    Float32,
    Float64,
}

impl Primitive {
    pub fn from_name(name: &str) -> Option<Self> {
        use Primitive::*;
        Some(match name {
            "bool" => Bool,
            "byte" => Byte,
            "char" => Char,
            "int8" => Int8,
            "uint8" => UInt8,
            "int16" => Int16,
            "uint16" => UInt16,
            "int32" => Int32,
            "uint32" => UInt32,
            "int64" => Int64,
            "uint64" => UInt64,
            "float32" => Float32,
            "float64" => Float64,
            _ => return None,
        })
    }

    /// Size in bytes on the wire, which is also its CDR alignment.
    pub fn size(self) -> usize {
        use Primitive::*;
        match self {
            Bool | Byte | Char | Int8 | UInt8 => 1,
            Int16 | UInt16 => 2,
            Int32 | UInt32 | Float32 => 4,
            Int64 | UInt64 | Float64 => 8,
        }
    }
}

/// A type name as a field writes it, before resolution: `pkg/Name`,
/// `pkg/msg/Name`, or a bare `Name`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TypeRef {
    pub package: Option<String>,
    pub name: String,
}

impl fmt::Display for TypeRef {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.package {
            Some(p) => write!(f, "{p}/{}", self.name),
            None => f.write_str(&self.name),
        }
    }
}

/// The element type of a field.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BaseType {
    Primitive(Primitive),
    /// `string` or `string<=N` (N in bytes, without the terminating NUL).
    String {
        bound: Option<usize>,
    },
    /// Parsed so that a schema naming it can still be read; no decoder
    /// supports it yet.
    WString {
        bound: Option<usize>,
    },
    Named(TypeRef),
}

/// Whether a field is one element or an array, and of what length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    Single,
    /// `T[N]`: exactly N elements, no count on the wire.
    Fixed(usize),
    /// `T[<=N]`: a sequence of at most N elements.
    Bounded(usize),
    /// `T[]`.
    Unbounded,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FieldType {
    pub base: BaseType,
    pub shape: Shape,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Field {
    pub name: String,
    pub ty: FieldType,
    /// Line of the schema text that declares it, for error messages.
    pub line: usize,
}

/// A fully qualified message type. `package` is empty when a schema names
/// its top-level type without one.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct TypeName {
    pub package: String,
    pub name: String,
}

impl TypeName {
    pub fn new(package: &str, name: &str) -> Self {
        TypeName {
            package: package.to_owned(),
            name: name.to_owned(),
        }
    }

    /// `pkg/Name`, `pkg/msg/Name` (any middle part, so that service and
    /// action types such as `pkg/srv/Foo_Request` are accepted too) or `Name`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let parts: Vec<&str> = s.split('/').collect();
        let (package, name) = match parts.as_slice() {
            [name] => ("", *name),
            [package, name] | [package, _, name] => (*package, *name),
            _ => {
                return Err(format!(
                    "`{s}` is not a type name (pkg/Name or pkg/msg/Name)"
                ));
            }
        };
        if (!package.is_empty() && !is_identifier(package)) || !is_identifier(name) {
            return Err(format!(
                "`{s}` is not a type name (pkg/Name or pkg/msg/Name)"
            ));
        }
        Ok(TypeName::new(package, name))
    }
}

impl fmt::Display for TypeName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.package.is_empty() {
            f.write_str(&self.name)
        } else {
            write!(f, "{}/msg/{}", self.package, self.name)
        }
    }
}

/// One message type: its fields in declaration order (constants left out).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MsgDef {
    pub name: TypeName,
    pub fields: Vec<Field>,
}

/// Every type a schema text defines, the first one being the top-level type.
#[derive(Debug, Clone)]
pub struct Schema {
    defs: Vec<MsgDef>,
    index: HashMap<TypeName, usize>,
}

/// `builtin_interfaces` types that some writers leave out of the schema
/// because every ROS 2 installation has them.
static BUILTINS: LazyLock<Vec<MsgDef>> = LazyLock::new(|| {
    let time_like = |name: &str| MsgDef {
        name: TypeName::new("builtin_interfaces", name),
        fields: vec![
            Field {
                name: "sec".into(),
                ty: FieldType {
                    base: BaseType::Primitive(Primitive::Int32),
                    shape: Shape::Single,
                },
                line: 0,
            },
            Field {
                name: "nanosec".into(),
                ty: FieldType {
                    base: BaseType::Primitive(Primitive::UInt32),
                    shape: Shape::Single,
                },
                line: 0,
            },
        ],
    };
    vec![time_like("Time"), time_like("Duration")]
});

impl Schema {
    /// Parses the schema of type `schema_name` (`pkg/msg/Name`). Only the
    /// syntax is checked here; whether every type a field names is defined
    /// is [`Schema::resolve`]'s question, asked for the types actually used.
    pub fn parse(schema_name: &str, text: &str) -> Result<Self, SchemaError> {
        let err = |line: usize, msg: String| SchemaError {
            schema: schema_name.to_owned(),
            line,
            msg,
        };
        let root = TypeName::parse(schema_name).map_err(|m| err(0, m))?;

        let mut defs: Vec<MsgDef> = Vec::new();
        let mut index = HashMap::new();
        // The section being read: its type (None until its `MSG:` line) and fields.
        let mut current: Option<MsgDef> = Some(MsgDef {
            name: root,
            fields: Vec::new(),
        });
        let mut finish = |def: MsgDef, defs: &mut Vec<MsgDef>| {
            // A type listed twice (some writers repeat shared dependencies)
            // keeps its first definition.
            if !index.contains_key(&def.name) {
                index.insert(def.name.clone(), defs.len());
                defs.push(def);
            }
        };

        for (i, raw) in text.lines().enumerate() {
            let line_no = i + 1;
            let trimmed = raw.trim();
            if trimmed.len() >= 3 && trimmed.bytes().all(|b| b == b'=') {
                if let Some(def) = current.take() {
                    finish(def, &mut defs);
                }
                continue;
            }
            let Some(def) = current.as_mut() else {
                if trimmed.is_empty() {
                    continue;
                }
                let Some(name) = trimmed.strip_prefix("MSG:") else {
                    return Err(err(
                        line_no,
                        "a section after a `===` line must start with `MSG: pkg/Name`".into(),
                    ));
                };
                let name = TypeName::parse(name.trim()).map_err(|m| err(line_no, m))?;
                current = Some(MsgDef {
                    name,
                    fields: Vec::new(),
                });
                continue;
            };
            if let Some(field) = parse_line(raw, line_no).map_err(|m| err(line_no, m))? {
                if def.fields.iter().any(|f| f.name == field.name) {
                    return Err(err(
                        line_no,
                        format!("field `{}` is declared twice in `{}`", field.name, def.name),
                    ));
                }
                def.fields.push(field);
            }
        }
        if let Some(def) = current.take() {
            finish(def, &mut defs);
        }
        Ok(Schema { defs, index })
    }

    /// The top-level type.
    pub fn root(&self) -> &MsgDef {
        // `parse` always stores the top-level section first.
        &self.defs[0]
    }

    /// Every type the text defines, in order of appearance.
    pub fn defs(&self) -> &[MsgDef] {
        &self.defs
    }

    /// The definition of `name`: from the text, else a builtin
    /// (`builtin_interfaces/Time`, `builtin_interfaces/Duration`).
    pub fn get(&self, name: &TypeName) -> Option<&MsgDef> {
        match self.index.get(name) {
            Some(&i) => self.defs.get(i),
            None => BUILTINS.iter().find(|d| &d.name == name),
        }
    }

    /// The type a field of a type in package `from_package` refers to. A
    /// bare name means the same package, except `Header`, which ROS 1-style
    /// schemas use for `std_msgs/Header`. On failure, returns the name that
    /// was looked for.
    pub fn resolve(&self, from_package: &str, r: &TypeRef) -> Result<&MsgDef, TypeName> {
        let wanted = TypeName::new(r.package.as_deref().unwrap_or(from_package), &r.name);
        if let Some(def) = self.get(&wanted) {
            return Ok(def);
        }
        if r.package.is_none() && r.name == "Header" {
            return self.get(&TypeName::new("std_msgs", "Header")).ok_or(wanted);
        }
        Err(wanted)
    }
}

/// One line of a section: `Ok(None)` for blank lines, comments and constants.
fn parse_line(line: &str, line_no: usize) -> Result<Option<Field>, String> {
    // `#` always starts a comment, as in rosidl; a `#` inside a string
    // constant or default only cuts text that is ignored anyway.
    let code = line.split('#').next().unwrap_or("").trim();
    if code.is_empty() {
        return Ok(None);
    }
    let Some((type_str, rest)) = code.split_once(char::is_whitespace) else {
        return Err(format!("`{code}` needs a type and a name"));
    };
    let rest = rest.trim_start();
    let name_end = rest
        .find(|c: char| c.is_whitespace() || c == '=')
        .unwrap_or(rest.len());
    let name = &rest[..name_end];
    if !is_identifier(name) {
        return Err(format!("`{name}` is not a valid field or constant name"));
    }
    if rest[name_end..].trim_start().starts_with('=') {
        // A constant: `int32 FOO=1`, `string S = "x"`.
        return Ok(None);
    }
    let ty = parse_type(type_str)?;
    Ok(Some(Field {
        name: name.to_owned(),
        ty,
        line: line_no,
    }))
}

fn parse_type(s: &str) -> Result<FieldType, String> {
    let (base, shape) = match s.strip_suffix(']') {
        Some(head) => {
            let open = head
                .rfind('[')
                .ok_or_else(|| format!("`{s}`: `]` without `[`"))?;
            let inside = &head[open + 1..];
            let shape = if inside.is_empty() {
                Shape::Unbounded
            } else if let Some(n) = inside.strip_prefix("<=") {
                Shape::Bounded(parse_size(n, s)?)
            } else {
                Shape::Fixed(parse_size(inside, s)?)
            };
            (&head[..open], shape)
        }
        None => (s, Shape::Single),
    };
    let base = if let Some(p) = Primitive::from_name(base) {
        BaseType::Primitive(p)
    } else if base == "string" {
        BaseType::String { bound: None }
    } else if base == "wstring" {
        BaseType::WString { bound: None }
    } else if let Some(n) = base.strip_prefix("string<=") {
        BaseType::String {
            bound: Some(parse_size(n, s)?),
        }
    } else if let Some(n) = base.strip_prefix("wstring<=") {
        BaseType::WString {
            bound: Some(parse_size(n, s)?),
        }
    } else {
        BaseType::Named(parse_type_ref(base)?)
    };
    Ok(FieldType { base, shape })
}

fn parse_type_ref(s: &str) -> Result<TypeRef, String> {
    let parts: Vec<&str> = s.split('/').collect();
    let (package, name) = match parts.as_slice() {
        [name] => (None, *name),
        [package, name] | [package, "msg", name] => (Some(*package), *name),
        _ => {
            return Err(format!(
                "`{s}` is not a type (a primitive, pkg/Name, pkg/msg/Name or Name)"
            ));
        }
    };
    if !package.is_none_or(is_identifier) || !is_identifier(name) {
        return Err(format!(
            "`{s}` is not a type (a primitive, pkg/Name, pkg/msg/Name or Name)"
        ));
    }
    Ok(TypeRef {
        package: package.map(str::to_owned),
        name: name.to_owned(),
    })
}

/// An array length or string bound: a positive integer.
fn parse_size(n: &str, ty: &str) -> Result<usize, String> {
    match n.parse::<usize>() {
        Ok(v) if v > 0 => Ok(v),
        _ => Err(format!("`{ty}`: `{n}` is not a positive size")),
    }
}

fn is_identifier(s: &str) -> bool {
    let mut chars = s.chars();
    chars.next().is_some_and(|c| c.is_ascii_alphabetic())
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
}

#[cfg(test)]
mod tests {
    use super::*;

    const SEP: &str =
        "================================================================================";

    /// `sensor_msgs/msg/JointState` as rosbag2 and mcap-ros2-support write it.
    fn joint_state_text() -> String {
        format!(
            "# This is a message that holds data to describe the state of a set of torque controlled joints.
#
# The state of each joint (revolute or prismatic) is defined by:
#  * the position of the joint (rad or m),
#
# All arrays in this message should have the same size, or be empty.

std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort
{SEP}
MSG: std_msgs/Header
# Standard metadata for higher-level stamped data types.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
{SEP}
MSG: builtin_interfaces/Time
# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 10e9).
uint32 nanosec
"
        )
    }

    fn single(base: BaseType) -> FieldType {
        FieldType {
            base,
            shape: Shape::Single,
        }
    }

    fn names(def: &MsgDef) -> Vec<&str> {
        def.fields.iter().map(|f| f.name.as_str()).collect()
    }

    #[test]
    fn joint_state_with_dependency_sections() {
        let s = Schema::parse("sensor_msgs/msg/JointState", &joint_state_text()).unwrap();
        let root = s.root();
        assert_eq!(root.name, TypeName::new("sensor_msgs", "JointState"));
        assert_eq!(
            names(root),
            ["header", "name", "position", "velocity", "effort"]
        );
        assert_eq!(
            root.fields[0].ty,
            single(BaseType::Named(TypeRef {
                package: Some("std_msgs".into()),
                name: "Header".into()
            }))
        );
        assert_eq!(root.fields[0].line, 8);
        assert_eq!(
            root.fields[1].ty,
            FieldType {
                base: BaseType::String { bound: None },
                shape: Shape::Unbounded
            }
        );
        assert_eq!(
            root.fields[2].ty,
            FieldType {
                base: BaseType::Primitive(Primitive::Float64),
                shape: Shape::Unbounded
            }
        );

        assert_eq!(s.defs().len(), 3);
        let header = s.resolve(
            "sensor_msgs",
            &TypeRef {
                package: Some("std_msgs".into()),
                name: "Header".into(),
            },
        );
        let header = header.unwrap();
        assert_eq!(names(header), ["stamp", "frame_id"]);
        let time = s.get(&TypeName::new("builtin_interfaces", "Time")).unwrap();
        assert_eq!(
            time.fields[0].ty,
            single(BaseType::Primitive(Primitive::Int32))
        );
        assert_eq!(
            time.fields[1].ty,
            single(BaseType::Primitive(Primitive::UInt32))
        );
        // The section's own text, not the builtin fallback (which has line 0).
        assert_eq!(time.fields[0].line, 26);
    }

    #[test]
    fn constants_defaults_comments_and_bounds() {
        let text = format!(
            "# header comment\r
int32 FOO=1\r
int32 BAR = -2  # spaced constant\r
string S=\"has # and = inside\"\r
string<=8 GREETING=\"hi\"\r
\r
int32 x 5\r
string\tlabel \"a=b\"   # a default holding `=` is still a default\r
string<=10 short\r
float64[3] xyz [1.0, 2.0, 3.0]\r
int8[<=4] few\r
string<=5[<=3] tags\r
wstring w\r
pkg_b/msg/Thing thing\r
Thing local\r
Header h\r
{SEP}\r
MSG: pkg_b/Thing\r
# only constants: an empty struct\r
uint8 KIND=3\r
"
        );
        let s = Schema::parse("pkg_a/msg/Mixed", &text).unwrap();
        let root = s.root();
        assert_eq!(
            names(root),
            [
                "x", "label", "short", "xyz", "few", "tags", "w", "thing", "local", "h"
            ]
        );
        let ty = |i: usize| &root.fields[i].ty;
        assert_eq!(ty(0), &single(BaseType::Primitive(Primitive::Int32)));
        assert_eq!(ty(1), &single(BaseType::String { bound: None }));
        assert_eq!(ty(2), &single(BaseType::String { bound: Some(10) }));
        assert_eq!(
            ty(3),
            &FieldType {
                base: BaseType::Primitive(Primitive::Float64),
                shape: Shape::Fixed(3)
            }
        );
        assert_eq!(
            ty(4),
            &FieldType {
                base: BaseType::Primitive(Primitive::Int8),
                shape: Shape::Bounded(4)
            }
        );
        assert_eq!(
            ty(5),
            &FieldType {
                base: BaseType::String { bound: Some(5) },
                shape: Shape::Bounded(3)
            }
        );
        assert_eq!(ty(6), &single(BaseType::WString { bound: None }));
        let thing = TypeRef {
            package: Some("pkg_b".into()),
            name: "Thing".into(),
        };
        assert_eq!(ty(7), &single(BaseType::Named(thing.clone())));

        let thing_def = s.resolve("pkg_a", &thing).unwrap();
        assert!(thing_def.fields.is_empty());
        // A bare name is looked for in the mentioning type's own package.
        let local = TypeRef {
            package: None,
            name: "Thing".into(),
        };
        assert_eq!(
            s.resolve("pkg_a", &local),
            Err(TypeName::new("pkg_a", "Thing"))
        );
        assert_eq!(
            s.resolve("pkg_b", &local).unwrap().name,
            TypeName::new("pkg_b", "Thing")
        );
    }

    #[test]
    fn bare_header_and_missing_builtins() {
        let text = format!(
            "Header header\n{SEP}\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
        );
        let s = Schema::parse("my_pkg/msg/Stamped", &text).unwrap();
        let header = TypeRef {
            package: None,
            name: "Header".into(),
        };
        assert_eq!(
            s.resolve("my_pkg", &header).unwrap().name,
            TypeName::new("std_msgs", "Header")
        );
        // builtin_interfaces/Time has no section here: the builtin stands in.
        let time = TypeRef {
            package: Some("builtin_interfaces".into()),
            name: "Time".into(),
        };
        let def = s.resolve("std_msgs", &time).unwrap();
        assert_eq!(names(def), ["sec", "nanosec"]);
        assert_eq!(
            def.fields[0].ty,
            single(BaseType::Primitive(Primitive::Int32))
        );
        let duration = TypeRef {
            package: Some("builtin_interfaces".into()),
            name: "Duration".into(),
        };
        assert!(s.resolve("std_msgs", &duration).is_ok());
        let other = TypeRef {
            package: Some("geometry_msgs".into()),
            name: "Pose".into(),
        };
        assert_eq!(
            s.resolve("my_pkg", &other),
            Err(TypeName::new("geometry_msgs", "Pose"))
        );
    }

    #[test]
    fn repeated_sections_keep_the_first() {
        let text = format!("a/B b\n{SEP}\nMSG: a/B\nint8 x\n{SEP}\nMSG: a/msg/B\nint64 y\n{SEP}\n");
        let s = Schema::parse("a/Top", &text).unwrap();
        assert_eq!(s.defs().len(), 2);
        assert_eq!(names(s.get(&TypeName::new("a", "B")).unwrap()), ["x"]);
    }

    #[test]
    fn syntax_errors_name_the_line() {
        let cases: &[(&str, usize, &str)] = &[
            ("int32 ok\nfloat64\n", 2, "needs a type and a name"),
            ("int32[0] a\n", 1, "not a positive size"),
            ("int32[x] a\n", 1, "not a positive size"),
            ("int32[<=] a\n", 1, "not a positive size"),
            ("string<=0 a\n", 1, "not a positive size"),
            ("int32] a\n", 1, "without `[`"),
            ("a/b/c/D x\n", 1, "is not a type"),
            ("pkg/srv/D x\n", 1, "is not a type"),
            ("int32 9lives\n", 1, "not a valid field"),
            ("int32 a\nint64 a\n", 2, "declared twice"),
            (
                "int32 a\n===\nint32 b\n",
                3,
                "must start with `MSG: pkg/Name`",
            ),
            ("int32 a\n===\nMSG: not a name\n", 3, "is not a type name"),
        ];
        for &(text, line, want) in cases {
            let e = Schema::parse("p/msg/T", text).unwrap_err();
            assert_eq!(e.line, line, "{text:?}: {e}");
            assert!(e.msg.contains(want), "{text:?}: {e}");
            assert!(
                e.to_string().starts_with("ros2msg schema `p/msg/T`, line "),
                "{e}"
            );
        }
        assert!(Schema::parse("", "int32 a\n").is_err());
        assert!(Schema::parse("a/b/c/d", "int32 a\n").is_err());
    }
}

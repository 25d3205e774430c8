#!/usr/bin/env python3
"""Write tests/data/cdr_vectors.json: ROS 2 CDR messages serialised by the real
Python writer (mcap-ros2-support), with the value its reader decodes them to.

The Rust CDR decoder (src/io/cdr.rs) is tested against these vectors, so the
test needs no Python. Regenerate with:

    python3 -m venv /tmp/cdrvenv
    /tmp/cdrvenv/bin/pip install mcap==1.6.0 mcap-ros2-support==0.6.0
    /tmp/cdrvenv/bin/python tests/python/make_cdr_vectors.py

Each vector holds the schema name and text (as an MCAP `ros2msg` schema
carries them), the message bytes as hex, and the expected value as a tagged
tree mirroring lvrep's `Value`:

    {"struct": [[name, v], ...]}   fields in declaration order
    {"int": n} / {"uint": n}       signed / unsigned integer scalars
    {"float": "<16 hex digits>"}   the f64 bit pattern (bit-exact, NaN-safe)
    {"bool": b}, {"string": s}
    {"floats": ["<hex>", ...]}     any array of numbers, widened to f64
    {"list": [v, ...]}             arrays of bool, string or messages

Values come from mcap_ros2's own reader decoding the bytes; the schema only
chooses the tag (int or uint, scalar or array). `char` is tagged unsigned:
ROS 2 maps it to uint8, while mcap_ros2 reads it as int8, so the vectors keep
chars in 0..=127 where the two agree.
"""

import json
import struct
import sys
from io import BytesIO
from pathlib import Path

import mcap_ros2
from mcap_ros2._cdr import CdrWriter, EncapsulationKind
from mcap_ros2._dynamic import (
    _for_each_msgdef,
    _write_complex_type,
    generate_dynamic,
    serialize_dynamic,
)

SEP = "=" * 80

TIME = """\
# This message communicates ROS Time defined here:
# https://design.ros2.org/articles/clock_and_time.html

# The seconds component, valid over all int32 values.
int32 sec

# The nanoseconds component, valid in the range [0, 10e9).
uint32 nanosec
"""

HEADER = """\
# Standard metadata for higher-level stamped data types.
# This is generally used to communicate timestamped data
# in a particular coordinate frame.

# Two-integer timestamp that is expressed as seconds and nanoseconds.
builtin_interfaces/Time stamp

# Transform frame with which this data is associated.
string frame_id
"""

JOINT_STATE = """\
# This is a message that holds data to describe the state of a set of torque controlled joints.
#
# The state of each joint (revolute or prismatic) is defined by:
#  * the position of the joint (rad or m),
#  * the velocity of the joint (rad/s or m/s) and
#  * the effort that is applied in the joint (Nm or N).
#
# Each joint is uniquely identified by its name
# The header specifies the time at which the joint states were recorded. All the joint states
# in one message have to be recorded at the same time.
#
# This message consists of a multiple arrays, one for each part of the joint state.
# The goal is to make each of the fields optional. When e.g. your joints have no
# effort associated with them, you can leave the effort array empty.
#
# All arrays in this message should have the same size, or be empty.
# This is the only way to uniquely associate the joint name with the correct
# states.

std_msgs/Header header

string[] name
float64[] position
float64[] velocity
float64[] effort
"""

FLOAT64_MULTI_ARRAY = """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

# Please look at the MultiArrayLayout message definition for
# documentation on all multiarrays.

MultiArrayLayout  layout        # specification of data layout
float64[]         data          # array of data
"""

MULTI_ARRAY_LAYOUT = """\
# This was originally provided as an example message.
# It is deprecated as of Foxy
# It is recommended to create your own semantically meaningful message.
# However if you would like to continue using this please use the equivalent in example_msgs.

# The multiarray declares a generic multi-dimensional array of a
# particular data type.  Dimensions are ordered from outer most
# to inner most.
#
# Accessors should ALWAYS be written in terms of dimension stride
# and specified outer-most dimension first.
#
# multiarray(i,j,k) = data[data_offset + dim_stride[1]*i + dim_stride[2]*j + k]
#
# A standard, 3-channel 640x480 image with interleaved color channels
# would be specified as:
#
# dim[0].label  = "height"
# dim[0].size   = 480
# dim[0].stride = 3*640*480 = 921600  (note dim[0] stride is just size of image)
# dim[1].label  = "width"
# dim[1].size   = 640
# dim[1].stride = 3*640 = 1920
# dim[2].label  = "channel"
# dim[2].size   = 3
# dim[2].stride = 3
#
# multiarray(i,j,k) refers to the ith row, jth column, and kth channel.

MultiArrayDimension[] dim # Array of dimension properties
uint32 data_offset        # padding elements at front of data
"""

MULTI_ARRAY_DIMENSION = """\
string label   # label of given dimension
uint32 size    # size of given dimension (in type units)
uint32 stride  # stride of given dimension
"""

# A made-up type that exercises every primitive, array form and nesting rule.
EVERYTHING = """\
# Constants are not serialised.
int32 FOO=1
string GREETING="hi"
uint8 LIMIT = 200

bool b
byte by
char ch
int8 i8 -5        # a default value, also not serialised
uint8 u8
int16 i16
uint16 u16
int32 i32
uint32 u32
int64 i64
uint64 u64
float32 f32
float64 f64
string s
string<=10 short_s
float64[3] fixed3
int8[] i8s
uint64[] u64s
int64[] no_i64s       # empty: its elements' 8-byte alignment must not apply
uint8 after_empty
bool[] flags
bool[2] flags2
string[] names
string<=5[<=3] few_names
float32[<=4] few_f32
uint8[] raw
int16[2] pair16
Point[] points        # bare name: same package
lvrep_test/Point[2] corners  # package named
Empty empty
Empty[] empties
uint8 tail
"""

POINT = """\
float64 x
float64 y
string label
"""

EMPTY = """\
# Nothing but a comment and a constant: ROS 2 sends one placeholder byte.
uint8 UNUSED=3
"""

TREE = """\
string name
Tree[] children
"""


def schema(*sections):
    """The top-level .msg text, then `MSG:` sections, as rosbag2 writes them."""
    text = sections[0]
    for name, body in sections[1:]:
        text += f"{SEP}\nMSG: {name}\n{body}"
    return text


JOINT_STATE_SCHEMA = schema(
    JOINT_STATE,
    ("std_msgs/Header", HEADER),
    ("builtin_interfaces/Time", TIME),
)

MULTI_ARRAY_SCHEMA = schema(
    FLOAT64_MULTI_ARRAY,
    ("std_msgs/MultiArrayLayout", MULTI_ARRAY_LAYOUT),
    ("std_msgs/msg/MultiArrayDimension", MULTI_ARRAY_DIMENSION),
)

EVERYTHING_SCHEMA = schema(
    EVERYTHING,
    ("lvrep_test/Point", POINT),
    ("lvrep_test/msg/Empty", EMPTY),
)

F32_TENTH = struct.unpack("<f", struct.pack("<f", 0.1))[0]

EVERYTHING_MSG = {
    "b": True,
    "by": 255,
    "ch": 65,
    "i8": -128,
    "u8": 200,
    "i16": -32768,
    "u16": 65535,
    "i32": -2147483648,
    "u32": 4294967295,
    "i64": -9223372036854775808,
    "u64": 18446744073709551615,
    "f32": 0.1,
    "f64": -0.0,
    "s": "",
    "short_s": "héllo",
    "fixed3": [1.5, float("nan"), float("-inf")],
    "i8s": [-1, 0, 127, -128],
    "u64s": [0, 1, 2**53 + 1, 2**64 - 1],
    "no_i64s": [],
    "after_empty": 7,
    "flags": [True, False, True],
    "flags2": [False, True],
    "names": ["alpha", "", "γάμμα"],
    "few_names": ["a", "bc"],
    "few_f32": [F32_TENTH, 3.0e38, -1.0e-45],
    "raw": b"\x00\x01\xfe\xff",
    "pair16": [-2, 300],
    "points": [
        {"x": 1.0, "y": 2.0, "label": "p0"},
        {"x": -3.25, "y": 1e-300, "label": ""},
    ],
    "corners": [
        {"x": 0.0, "y": 0.0, "label": "lo"},
        {"x": 10.0, "y": 20.0, "label": "hi"},
    ],
    "empty": {},
    "empties": [{}, {}],
    "tail": 9,
}


def vectors():
    """(name, schema name, schema text, message, big endian)."""
    yield (
        "joint_state",
        "sensor_msgs/msg/JointState",
        JOINT_STATE_SCHEMA,
        {
            "header": {"stamp": {"sec": 1700000000, "nanosec": 123456789}, "frame_id": "base_link"},
            "name": ["shoulder", "elbow", "wrist"],
            "position": [0.5, -1.25, 3.141592653589793],
            "velocity": [0.0, 0.1, -0.2],
            "effort": [],
        },
        False,
    )
    yield (
        "joint_state_negative_time",
        "sensor_msgs/msg/JointState",
        JOINT_STATE_SCHEMA,
        {
            "header": {"stamp": {"sec": -5, "nanosec": 0}, "frame_id": ""},
            "name": [],
            "position": [],
            "velocity": [],
            "effort": [1e308],
        },
        False,
    )
    yield (
        "float64_multi_array",
        "std_msgs/msg/Float64MultiArray",
        MULTI_ARRAY_SCHEMA,
        {
            "layout": {
                "dim": [
                    {"label": "rows", "size": 2, "stride": 6},
                    {"label": "cols", "size": 3, "stride": 3},
                ],
                "data_offset": 1,
            },
            "data": [9.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
        },
        False,
    )
    yield ("everything", "lvrep_test/msg/Everything", EVERYTHING_SCHEMA, EVERYTHING_MSG, False)
    yield ("everything_big_endian", "lvrep_test/msg/Everything", EVERYTHING_SCHEMA, EVERYTHING_MSG, True)
    yield (
        "tree",
        "lvrep_test/msg/Tree",
        TREE,
        {
            "name": "root",
            "children": [
                {"name": "a", "children": [{"name": "a1", "children": []}]},
                {"name": "b", "children": []},
            ],
        },
        False,
    )


def msgdefs_of(schema_name, schema_text):
    """Every message definition of a schema, keyed `pkg/Name`, as mcap_ros2 resolves them."""
    defs = {}

    def add(_full, short, msgdef):
        defs[short] = msgdef

    _for_each_msgdef(schema_name, schema_text, add)
    return defs


def encode(schema_name, schema_text, msg, big_endian):
    if not big_endian:
        return serialize_dynamic(schema_name, schema_text)[schema_name](msg)
    # The public encoder always writes little endian; the same writer code
    # with a big-endian CdrWriter gives the bytes a big-endian peer would send.
    defs = msgdefs_of(schema_name, schema_text)
    short = schema_name.split("/")[0] + "/" + schema_name.split("/")[-1]
    out = BytesIO()
    writer = CdrWriter(out, kind=EncapsulationKind.CDR_BE)
    _write_complex_type(defs[short].msg_name, defs[short].fields, defs, msg, writer)
    return out.getvalue()


UNSIGNED = {"byte", "char", "uint8", "uint16", "uint32", "uint64"}
SIGNED = {"int8", "int16", "int32", "int64"}
FLOATS = {"float32", "float64"}


def f64_hex(x):
    return struct.pack(">d", float(x)).hex()


def scalar(type_name, v):
    if type_name in UNSIGNED:
        return {"uint": int(v)}
    if type_name in SIGNED:
        return {"int": int(v)}
    if type_name in FLOATS:
        return {"float": f64_hex(v)}
    if type_name == "bool":
        return {"bool": bool(v)}
    if type_name == "string":
        return {"string": v}
    raise ValueError(f"no tag for {type_name}")


def tagged(defs, msgdef, msg):
    """The decoded message as the tagged tree the Rust test compares against."""
    fields = []
    for field in msgdef.fields:
        t = field.type
        v = getattr(msg, field.name)
        if not t.is_primitive_type():
            nested = defs[f"{t.pkg_name}/{t.type}"]
            if t.is_array:
                out = {"list": [tagged(defs, nested, item) for item in v]}
            else:
                out = tagged(defs, nested, v)
        elif t.is_array:
            if t.type in UNSIGNED | SIGNED | FLOATS:
                # uint8[] comes back as bytes: iterating gives the ints.
                out = {"floats": [f64_hex(x) for x in v]}
            else:
                out = {"list": [scalar(t.type, x) for x in v]}
        else:
            out = scalar(t.type, v)
        fields.append([field.name, out])
    return {"struct": fields}


def main():
    out_path = Path(__file__).resolve().parents[1] / "data" / "cdr_vectors.json"
    result = []
    for name, schema_name, schema_text, msg, big_endian in vectors():
        data = encode(schema_name, schema_text, msg, big_endian)
        decoded = generate_dynamic(schema_name, schema_text)[schema_name](data)
        defs = msgdefs_of(schema_name, schema_text)
        short = schema_name.split("/")[0] + "/" + schema_name.split("/")[-1]
        result.append(
            {
                "name": name,
                "schema_name": schema_name,
                "schema_text": schema_text,
                "cdr_hex": data.hex(),
                "expected": tagged(defs, defs[short], decoded),
            }
        )
    doc = {
        "generator": "tests/python/make_cdr_vectors.py",
        "mcap_ros2_support": mcap_ros2.__version__,
        "vectors": result,
    }
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json.dumps(doc, indent=1, ensure_ascii=False) + "\n")
    print(f"wrote {len(result)} vectors to {out_path}", file=sys.stderr)


if __name__ == "__main__":
    main()

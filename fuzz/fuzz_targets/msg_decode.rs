//! The schema-driven decoder: the input is a definition text and a payload
//! (split at the first NUL byte), parsed as a ROS 2 and as a ROS 1
//! definition and decoded on both wires with every field needed. Errors
//! are fine; panics, aborts and unbounded allocations are not. A payload
//! after a known tracker schema (input starting with 0xFF) exercises the
//! decoder on a realistic type with arbitrary bytes.
#![no_main]

use coworker::io::msg::decode::{Decoder, Need, Wire};
use coworker::io::msg::schema::{Dialect, Schema};
use libfuzzer_sys::fuzz_target;

const MARKERS: &str = "visualization_msgs/Marker[] markers\n================\nMSG: visualization_msgs/Marker\nstd_msgs/Header header\nstring ns\nint32 id\nint32 type\ngeometry_msgs/Pose pose\nfloat32[4] color\nbuiltin_interfaces/Duration lifetime\ngeometry_msgs/Point[] points\nstring text\nbyte[] data\nchar c\nwstring w\nint64[<=3] b\n================\nMSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n================\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n================\nMSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n";

fn decode_all(type_name: &str, text: &str, payload: &[u8]) {
    for dialect in [Dialect::Ros2, Dialect::Ros1] {
        let Ok(s) = Schema::parse_dialect(type_name, text, dialect) else {
            continue;
        };
        for wire in [Wire::Cdr, Wire::Ros1] {
            let need = Need::all(&s);
            let d = Decoder::new(s.clone(), need, wire, 4096);
            let _ = d.decode(payload);
        }
    }
}

fuzz_target!(|data: &[u8]| {
    if let Some((&0xFF, payload)) = data.split_first() {
        decode_all("visualization_msgs/msg/MarkerArray", MARKERS, payload);
        return;
    }
    let (text, payload) = match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[][..]),
    };
    decode_all("fuzz_msgs/msg/T", &String::from_utf8_lossy(text), payload);
});

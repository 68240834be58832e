//! Foxglove message paths: arbitrary text parsed as a topic path and as a
//! relative (person-id) path, checked against a tracker schema with every
//! kind of field, and evaluated on a decoded message. A path that parses
//! prints back to text that parses to the same path.
#![no_main]

use coworker::io::msg::path::{parse_relative, MessagePath};
use coworker::io::msg::{Extract, Positions, Selector};
use coworker::io::msg::decode::Wire;
use coworker::io::msg::path::Want;
use libfuzzer_sys::fuzz_target;

const PEOPLE: &str = "std_msgs/Header header\npeople_msgs/Person[] people\nfloat64[3] v\nint32[] ids\n================\nMSG: people_msgs/Person\nstring name\nuint64 track_id\ngeometry_msgs/Point position\nfloat32[3] p3\nbool ok\n================\nMSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n";

/// Two people (CDR, little endian), built by hand.
fn payload() -> Vec<u8> {
    fn align(b: &mut Vec<u8>, n: usize) {
        while (b.len() - 4) % n != 0 {
            b.push(0);
        }
    }
    fn string(b: &mut Vec<u8>, s: &str) {
        align(b, 4);
        b.extend_from_slice(&(s.len() as u32 + 1).to_le_bytes());
        b.extend_from_slice(s.as_bytes());
        b.push(0);
    }
    let mut b = vec![0, 1, 0, 0];
    b.extend_from_slice(&5i32.to_le_bytes());
    b.extend_from_slice(&7u32.to_le_bytes());
    string(&mut b, "cell");
    align(&mut b, 4);
    b.extend_from_slice(&2u32.to_le_bytes());
    for (i, name) in ["alice", "bob"].iter().enumerate() {
        string(&mut b, name);
        align(&mut b, 8);
        b.extend_from_slice(&(i as u64 + 7).to_le_bytes());
        for v in [1.0f64 + i as f64, 2.0, 0.5] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for v in [0.1f32, 0.2, 0.3] {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b.push(1);
    }
    align(&mut b, 8);
    for v in [1.0f64, 2.0, 3.0] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    b.extend_from_slice(&2u32.to_le_bytes());
    b.extend_from_slice(&1i32.to_le_bytes());
    b.extend_from_slice(&2i32.to_le_bytes());
    b
}

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let (main, id) = match text.split_once('\n') {
        Some((a, b)) => (a.to_string(), Some(b.to_string())),
        None => (text.to_string(), None),
    };
    let _ = parse_relative(&main);
    let Ok(path) = MessagePath::parse(&main) else {
        return;
    };
    let again = MessagePath::parse(&path.to_string()).expect("a printed path parses");
    assert_eq!(path, again, "{main:?} printed as {path}");
    let person_id = id.and_then(|t| parse_relative(&t).ok().map(|s| (t, s)));
    let sel = Selector {
        worker: path,
        person_id,
        person_id_divisor: Some(3),
    };
    let p = payload();
    for want in [Want::Position, Want::Any] {
        if let Ok(x) = Extract::with_want("people_msgs/msg/People", PEOPLE, Wire::Cdr, &sel, 64, want) {
            let mut out = Positions::default();
            let _ = x.extract(&p, &mut out);
            let _ = x.values(&p);
        }
    }
});

//! Shared by the reader targets: the input written as a file of one kind
//! and read through `inspect`, `read_worker`, `read_people` with a
//! message path (the dynamic decoder) and the audit's JointState and TF
//! link-frame readers.
use coworker::io::msg::path::MessagePath;
use coworker::io::msg::Selector;
use coworker::io::people::Source;
use coworker::io::recording::{inspect, read_people, read_worker, ReadOptions};
use std::path::PathBuf;

fn path(ext: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("coworker-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp dir");
    dir.join(format!("input.{ext}"))
}

pub fn read_as(ext: &str, data: &[u8]) {
    let p = path(ext);
    std::fs::write(&p, data).expect("write input");
    let mut opts =
        ReadOptions::from_cell(&coworker::cell::CellParams::default().check().expect("cell"));
    opts.record_length_limit = 1 << 20;
    opts.max_array_len = 4096;
    if let Ok(w) = read_worker(&p, &opts) {
        assert_eq!(w.messages, w.samples.len());
        let _ = coworker::track::prepare(&w.samples, 0.03, 5.0);
    }
    let _ = inspect(&p, &opts, 0.03, 5.0);
    let sel = Selector {
        worker: MessagePath::parse("/people/poses.poses[:].position").expect("path"),
        person_id: None,
        person_id_divisor: None,
    };
    let _ = read_people(&p, &opts, &Source::Path(sel));
    let names = ["shoulder".to_string(), "elbow".to_string()];
    if let Ok(r) = coworker::io::robot::read_joints(&p, &opts, "/arm/joint_states", &names) {
        assert_eq!(r.joints.t_ns.len(), r.joints.q.len());
        assert!(r.joints.t_ns.windows(2).all(|w| w[0] < w[1]));
    }
    let frames = ["arm_base".to_string(), "forearm".to_string(), "tool".to_string()];
    if let Ok(r) = coworker::io::robot::read_frames(&p, &opts, &frames, None) {
        let f = &r.frames;
        assert_eq!(f.t_ns.len(), f.points.len());
        assert!(f.t_ns.windows(2).all(|w| w[0] < w[1]));
        assert!(f.points.iter().all(|p| p.len() == 3 && p.iter().flatten().all(|v| v.is_finite())));
    }
}

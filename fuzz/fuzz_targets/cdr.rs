//! CDR decoders: arbitrary payloads; a decoded PointStamped re-encodes to a
//! payload that decodes to the same message.
#![no_main]

use coworker::io::cdr;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(m) = cdr::decode_point_stamped(data) {
        let again = cdr::decode_point_stamped(&cdr::encode_point_stamped(&m)).expect("round trip");
        assert_eq!(format!("{m:?}"), format!("{again:?}"));
    }
    let _ = cdr::decode_pose_stamped(data);
    if let Ok(m) = cdr::decode_joint_state(data) {
        let again = cdr::decode_joint_state(&cdr::encode_joint_state(&m)).expect("round trip");
        assert_eq!(format!("{m:?}"), format!("{again:?}"));
    }
    let _ = cdr::decode_stamped_xy(data);
});

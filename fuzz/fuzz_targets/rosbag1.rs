//! The rosbag1 reader: arbitrary bytes as a `.bag` file through `inspect`,
//! `read_worker` and `read_people`. Errors are fine; panics, aborts and
//! unbounded allocations are not.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "read_as.rs"]
mod read_as;

fuzz_target!(|data: &[u8]| read_as::read_as("bag", data));

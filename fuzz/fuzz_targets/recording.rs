//! Recording reader: arbitrary bytes as an `.mcap` file through the same
//! `inspect` and `read_worker` the CLI calls. Errors are fine; panics,
//! aborts and unbounded allocations are not.
#![no_main]

use libfuzzer_sys::fuzz_target;

#[path = "read_as.rs"]
mod read_as;

fuzz_target!(|data: &[u8]| read_as::read_as("mcap", data));

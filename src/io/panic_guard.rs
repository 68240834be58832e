//! Third-party decoders that panic on corrupt input (polars' Parquet
//! metadata reader does: `thrift bool field`) are called through [`catch`],
//! which turns the panic into an error. The binary's panic hook stays quiet
//! for a panic caught here ([`is_quiet`]), so the user sees one clear error
//! naming the file instead of a crash report.

use std::cell::Cell;
use std::panic::{catch_unwind, AssertUnwindSafe};

thread_local! {
    static QUIET: Cell<bool> = const { Cell::new(false) };
}

/// Whether the current thread is inside [`catch`] (for panic hooks).
pub fn is_quiet() -> bool {
    QUIET.with(Cell::get)
}

/// Runs `f`, returning the panic message as an error if it panics.
pub fn catch<T>(f: impl FnOnce() -> T) -> Result<T, String> {
    let was = QUIET.with(|q| q.replace(true));
    let r = catch_unwind(AssertUnwindSafe(f));
    QUIET.with(|q| q.set(was));
    r.map_err(|p| {
        p.downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".into())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_becomes_an_error_and_the_flag_is_restored() {
        assert!(!is_quiet());
        let r: Result<(), String> = catch(|| {
            assert!(is_quiet());
            panic!("thrift bool field")
        });
        assert_eq!(r, Err("thrift bool field".to_string()));
        assert!(!is_quiet());
        assert_eq!(catch(|| 7), Ok(7));
    }
}

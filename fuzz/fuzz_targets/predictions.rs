//! Fuzz target `predictions`: see `focalpose::fuzzing::predictions` (the replay test calls
//! the same function on every committed corpus and crash file).
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = focalpose::fuzzing::predictions(data);
});

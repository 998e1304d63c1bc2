//! Fuzz target `solve_csv`: the station CSV of `borelink solve`, then the solver and the
//! parameter file it writes. The body is `csvin::fuzz_entry` in the CLI's own module (included
//! by path: the CLI is a binary crate), shared with its corpus replay unit test.
#![no_main]

// `csvin` counts its lines with the CLI's `csvlines` (as `crate::csvlines`).
#[path = "../../crates/cli/src/csvlines.rs"]
#[allow(dead_code)]
mod csvlines;

#[path = "../../crates/cli/src/solve/csvin.rs"]
#[allow(dead_code)] // the CLI uses the rest of the module
mod csvin;

libfuzzer_sys::fuzz_target!(|data: &[u8]| csvin::fuzz_entry(data));

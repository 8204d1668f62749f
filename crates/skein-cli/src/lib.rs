//! The library half of the `skein` command: loading, validating and reporting scenarios, and
//! writing starter files. The binary (`src/main.rs`) adds running, figures and reports; this
//! part is a library so that tests (e.g. the fuzz tests) can call the loader in-process.
//!
//! One rule for all of the CLI: print only through [`out`]'s macros (a closed pipe is a quiet
//! exit, never a panic).

#![warn(clippy::print_stdout, clippy::print_stderr)]

pub mod diagnostics;
pub mod init;
pub mod load;
pub mod out;
pub mod validate;

//! The library half of the `skein` command: loading, validating and reporting scenarios, and
//! writing starter files. The binary (`src/main.rs`) adds running, figures and reports; this
//! part is a library so that tests (e.g. the fuzz tests) can call the loader in-process.
//!
//! Two rules for all of the CLI: print only through [`mod@out`]'s macros (a closed pipe is a quiet
//! exit, never a panic), and write files only through [`atomic`] (a file under its real name
//! is whole).

#![warn(clippy::print_stdout, clippy::print_stderr)]

pub mod atomic;
pub mod diagnostics;
pub mod digest;
pub mod init;
pub mod load;
pub mod out;
pub mod progress;
pub mod validate;

//! The library half of the `skein` command: loading, validating and reporting scenarios, and
//! writing starter files. The binary (`src/main.rs`) adds running, figures and reports; this
//! part is a library so that tests (e.g. the fuzz tests) can call the loader in-process.

pub mod diagnostics;
pub mod init;
pub mod load;
pub mod validate;

//! The terminal streams, written without panicking.
//!
//! `print!` and `eprint!` panic when the write fails, which is what a closed pipe does
//! (`skein analyze paper --json | head`). Everything the CLI prints goes through the macros
//! here instead ([`outln!`](crate::outln), [`out!`](macro@crate::out) for stdout,
//! [`errln!`](crate::errln) for stderr):
//!
//! - a write to stdout returns a `Result`; a closed pipe (`EPIPE`) becomes [`StdoutClosed`],
//!   which `main` turns into a quiet exit with status 0 — the reader had all it wanted, as
//!   `head` means it. Any other error is reported (exit status 1). Unwinding through `?`
//!   rather than dying by `SIGPIPE` lets destructors run: temporary output files are removed
//!   (see [`crate::atomic`]), the trajectory writer is joined, the bench's scratch folder is
//!   deleted, and the exit status is one of the documented ones.
//! - a write to stderr is best-effort: a message about a failure has nowhere else to go, and
//!   losing a progress note must not stop a run. (The progress bar is indicatif's, drawn on
//!   stderr only when it is a terminal; indicatif ignores write errors itself.)

use std::fmt;
use std::io::{self, Write};

/// Stdout was closed by its reader (`EPIPE`): not a failure, nothing more to print.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StdoutClosed;

impl fmt::Display for StdoutClosed {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("stdout was closed by its reader")
    }
}
impl std::error::Error for StdoutClosed {}

/// Whether `e`, or anything it wraps, is a closed stdout.
pub fn is_stdout_closed(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.is::<StdoutClosed>())
}

/// Writes `args` to stdout and flushes; a closed pipe is [`StdoutClosed`].
pub fn stdout(args: fmt::Arguments<'_>) -> anyhow::Result<()> {
    write_to(&mut io::stdout().lock(), args)
}

/// [`stdout`] on any writer (the tests use one that fails).
fn write_to(w: &mut impl Write, args: fmt::Arguments<'_>) -> anyhow::Result<()> {
    match w.write_fmt(args).and_then(|()| w.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::BrokenPipe => Err(StdoutClosed.into()),
        Err(e) => Err(anyhow::Error::new(e).context("cannot write to stdout")),
    }
}

/// Writes `args` to stderr, ignoring failure (there is nowhere left to report it).
pub fn stderr(args: fmt::Arguments<'_>) {
    let mut e = io::stderr().lock();
    let _ = e.write_fmt(args).and_then(|()| e.flush());
}

/// `print!` that returns `anyhow::Result<()>` instead of panicking (see [`mod@crate::out`]).
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::out::stdout(format_args!($($arg)*))
    };
}

/// `println!` that returns `anyhow::Result<()>` instead of panicking (see [`mod@crate::out`]).
#[macro_export]
macro_rules! outln {
    () => {
        $crate::out::stdout(format_args!("\n"))
    };
    ($($arg:tt)*) => {
        $crate::out::stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `eprintln!` that never panics: a failed write to stderr is ignored (see [`mod@crate::out`]).
#[macro_export]
macro_rules! errln {
    ($($arg:tt)*) => {
        $crate::out::stderr(format_args!("{}\n", format_args!($($arg)*)))
    };
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Failing(io::ErrorKind);
    impl Write for Failing {
        fn write(&mut self, _: &[u8]) -> io::Result<usize> {
            Err(io::Error::from(self.0))
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn broken_pipe_is_stdout_closed_and_other_errors_are_not() {
        let e = write_to(&mut Failing(io::ErrorKind::BrokenPipe), format_args!("x")).unwrap_err();
        assert!(is_stdout_closed(&e), "{e:#}");
        // Still recognised under added context.
        assert!(is_stdout_closed(&e.context("printing the summary")));
        let e = write_to(&mut Failing(io::ErrorKind::Other), format_args!("x")).unwrap_err();
        assert!(!is_stdout_closed(&e));
        assert!(format!("{e:#}").starts_with("cannot write to stdout: "), "{e:#}");
        let mut ok = Vec::new();
        write_to(&mut ok, format_args!("{}-{}", 1, 2)).unwrap();
        assert_eq!(ok, b"1-2");
    }
}

//! Progress bars: one look for every command (a count, a rate and an ETA), drawn on stderr
//! only when it is a terminal and the command is not `--quiet`, so that logs and pipes never
//! get them.

use indicatif::{ProgressBar, ProgressStyle};
use std::io::IsTerminal;

/// Whether a command may draw a bar: stderr is a terminal and the command is not quiet.
pub fn wanted(quiet: bool) -> bool {
    !quiet && std::io::stderr().is_terminal()
}

/// A bar over `len` items of `unit` (e.g. "steps", "runs", "cases"); its message, if set,
/// names the part under way.
pub fn bar(len: u64, unit: &str) -> ProgressBar {
    let b = ProgressBar::new(len);
    let template =
        format!("{{spinner}} {{bar:40}} {{pos}}/{{len}} {unit}  {{per_sec}}  {{elapsed_precise}} eta {{eta}}  {{msg}}");
    b.set_style(ProgressStyle::with_template(&template).expect("the template is valid for every unit"));
    b
}

#[cfg(test)]
mod tests {
    #[test]
    fn every_unit_makes_a_valid_template() {
        for unit in ["steps", "runs", "cases", "{odd}"] {
            let b = super::bar(10, unit);
            b.inc(3);
            assert_eq!(b.position(), 3);
        }
    }
}

//! Output helpers shared by the commands: the `--json` summary on stdout.

use serde_json::Value;

/// Prints `summary` as pretty JSON on stdout when `json` is set, else calls `human` to print the
/// human-readable form.
pub fn emit(json: bool, summary: &Value, human: impl FnOnce()) {
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(summary).expect("a serde_json::Value always serialises")
        );
    } else {
        human();
    }
}

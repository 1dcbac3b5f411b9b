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

/// The successes of `outcomes` in order, and each failure's message (also printed as a warning):
/// a subject or pair whose fit fails is a result too, reported and left out of the table.
pub fn successes_and_failures<T, E: std::fmt::Display>(
    outcomes: Vec<Result<T, E>>,
) -> (Vec<T>, Vec<String>) {
    let mut successes = Vec::new();
    let mut failures = Vec::new();
    for outcome in outcomes {
        match outcome {
            Ok(value) => successes.push(value),
            Err(error) => {
                eprintln!("warning: {error}");
                failures.push(error.to_string());
            }
        }
    }
    (successes, failures)
}

#[cfg(test)]
mod tests {
    #[test]
    fn failed_subjects_are_reported_and_the_others_kept_in_order() {
        let outcomes: Vec<Result<u32, String>> =
            vec![Ok(1), Err("subject 002: alignment failed".into()), Ok(3)];
        let (kept, failed) = super::successes_and_failures(outcomes);
        assert_eq!(kept, vec![1, 3]);
        assert_eq!(failed, vec!["subject 002: alignment failed".to_owned()]);
    }
}

//! Bad input to the arm's commands: `ik`, `fk`, `plan`, `workspace`, `config check`.

use super::Case;

pub fn cases() -> Vec<Case> {
    vec![
        Case::new(
            "ik with a target out of reach",
            &["ik", "200", "0", "1"],
            2,
            "unreachable",
        ),
        Case::new(
            "config check of a missing file",
            &["config", "check", "{tmp}/none.toml"],
            1,
            "none.toml",
        ),
    ]
}

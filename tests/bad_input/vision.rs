//! Bad input to the vision commands: `locate`, `calibrate camera|table`,
//! `sift-model`, `dataset`, `eval`.

use super::Case;

pub fn cases() -> Vec<Case> {
    vec![Case::new(
        "locate a missing picture",
        &["locate", "{tmp}/none.png"],
        1,
        "none.png",
    )]
}

//! Bad input to the arm's commands: `ik`, `fk`, `plan`, `workspace`, `config check`.

use std::path::Path;

use super::Case;

/// The default cell with one text replaced, written to `{tmp}/cell.toml`.
fn cell_with(tmp: &Path, from: &str, to: &str) {
    let text = pickcell::config::DEFAULT_CELL_TOML;
    assert_eq!(text.matches(from).count(), 1, "`{from}` once in the cell");
    std::fs::write(tmp.join("cell.toml"), text.replacen(from, to, 1)).unwrap();
}

fn place_far_off(tmp: &Path) {
    cell_with(tmp, "[place]\nx_cm = 4.0", "[place]\nx_cm = 400.0");
}

fn place_below_the_table_edge(tmp: &Path) {
    cell_with(
        tmp,
        "[place]\nx_cm = 4.0\ny_cm = 4.0",
        "[place]\nx_cm = 4.0\ny_cm = -3.0",
    );
}

/// On the table, but 28 cm from the base: out of the arm's reach.
fn place_out_of_reach(tmp: &Path) {
    cell_with(
        tmp,
        "[place]\nx_cm = 4.0\ny_cm = 4.0",
        "[place]\nx_cm = 0.0\ny_cm = 20.0",
    );
}

/// The camera post's keep-out zone moved over the place spot (4, 4) cm.
fn place_in_keepout(tmp: &Path) {
    cell_with(
        tmp,
        "x_cm = [27.0, 30.0]\ny_cm = [17.0, 20.0]",
        "x_cm = [3.0, 5.0]\ny_cm = [3.0, 5.0]",
    );
}

fn nan_key(tmp: &Path) {
    cell_with(tmp, "base_x_cm = 15.0", "base_x_cm = nan");
}

fn syntax_error(tmp: &Path) {
    cell_with(tmp, "forearm_cm = 11.3", "forearm_cm = = 11.3");
}

fn unknown_key(tmp: &Path) {
    cell_with(
        tmp,
        "forearm_cm = 11.3",
        "forearm_cm = 11.3\nforarm_length = 3",
    );
}

fn existing_png(tmp: &Path) {
    std::fs::write(tmp.join("ws.png"), b"an earlier map").unwrap();
}

pub fn cases() -> Vec<Case> {
    vec![
        // --- ik
        Case::new(
            "ik with a target out of reach",
            &["ik", "200", "0", "1"],
            2,
            "(200, 0, 1) cm is not reachable: out of reach",
        ),
        Case::new(
            "ik with a target below the table",
            &["ik", "15", "10", "-5"],
            2,
            "below the table surface",
        ),
        Case::new(
            "ik with x nan",
            &["ik", "nan", "10", "1"],
            2,
            "invalid value 'nan' for '<X>': `nan` is not a finite number",
        ),
        Case::new(
            "ik with z infinite",
            &["ik", "10", "10", "inf"],
            2,
            "invalid value 'inf' for '<Z>'",
        ),
        Case::new(
            "ik --pitch nan blames the flag",
            &["ik", "10", "10", "1", "--pitch", "nan"],
            2,
            "invalid value 'nan' for '--pitch <PITCH>'",
        ),
        Case::new(
            "ik with a word for x",
            &["ik", "ten", "10", "1"],
            2,
            "`ten` is not a number",
        ),
        Case::new(
            "ik with a config that cannot be read",
            &["--config", "{tmp}/none.toml", "ik", "10", "10", "1"],
            1,
            "none.toml: cannot read",
        ),
        // --- fk
        Case::new(
            "fk with a nan angle",
            &["fk", "nan", "0", "0", "0"],
            2,
            "invalid value 'nan' for '<BASE>': `nan` is not a finite number",
        ),
        Case::new(
            "fk with an infinite wrist",
            &["fk", "0", "90", "-90", "-inf"],
            2,
            "invalid value '-inf' for '<WRIST>'",
        ),
        Case::new(
            "fk with three angles",
            &["fk", "0", "90", "-90"],
            2,
            "required arguments were not provided",
        ),
        // --- plan
        Case::new(
            "plan --angle nan blames the flag",
            &["plan", "13", "10", "--angle", "nan"],
            2,
            "invalid value 'nan' for '--angle <ANGLE>'",
        ),
        Case::new(
            "plan with x nan",
            &["plan", "nan", "10"],
            2,
            "invalid value 'nan' for '[X]'",
        ),
        Case::new(
            "plan off the workspace",
            &["plan", "100", "100"],
            1,
            "outside the workspace",
        ),
        Case::new(
            "plan of an unknown class",
            &["plan", "--class", "nosuch"],
            1,
            "unknown class `nosuch`",
        ),
        Case::new(
            "plan at an infeasible grasp angle",
            &["plan", "13", "10", "--angle", "0"],
            1,
            "grasp angle infeasible",
        ),
        // --- workspace
        Case::new(
            "workspace --z nan writes no map",
            &["workspace", "--z", "nan", "--png", "{tmp}/ws.png"],
            2,
            "invalid value 'nan' for '--z <Z>'",
        )
        .untouched(&["ws.png"]),
        Case::new(
            "workspace --z -inf keeps an earlier map",
            &["workspace", "--z", "-inf", "--png", "{tmp}/ws.png"],
            2,
            "`-inf` is not a finite number",
        )
        .untouched(&["ws.png"])
        .setup(existing_png),
        Case::new(
            "workspace into a missing folder names the file and the OS reason",
            &["workspace", "--png", "{tmp}/no/such/dir/ws.png"],
            1,
            "ws.png: cannot write: No such file or directory (os error 2)",
        ),
        Case::new(
            "workspace into a file of no picture format",
            &["workspace", "--png", "{tmp}/ws.xyz"],
            1,
            "ws.xyz: cannot write",
        )
        .untouched(&["ws.xyz"]),
        Case::new("workspace without --png", &["workspace"], 2, "--png <OUT>"),
        // --- config check
        Case::new(
            "config check of a missing file",
            &["config", "check", "{tmp}/none.toml"],
            1,
            "none.toml",
        ),
        Case::new(
            "config check of a place spot far off the table",
            &["config", "check", "{tmp}/cell.toml"],
            1,
            "key `place.x_cm`: 400: the place spot is off the table (workspace.x_cm is 0..30 cm)",
        )
        .setup(place_far_off),
        Case::new(
            "config check of a place spot off the table's edge",
            &["config", "check", "{tmp}/cell.toml"],
            1,
            "key `place.y_cm`: -3: the place spot is off the table",
        )
        .setup(place_below_the_table_edge),
        Case::new(
            "config check of a place spot out of the arm's reach",
            &["config", "check", "{tmp}/cell.toml"],
            1,
            "key `place`: the arm cannot reach the place spot (0, 20) cm",
        )
        .setup(place_out_of_reach),
        Case::new(
            "config check of a place spot in a keep-out zone",
            &["config", "check", "{tmp}/cell.toml"],
            1,
            "keep-out zone `camera-post`",
        )
        .setup(place_in_keepout),
        Case::new(
            "config check --json of a place spot off the table",
            &["config", "check", "--json", "{tmp}/cell.toml"],
            1,
            "\"valid\":false",
        )
        .setup(place_far_off),
        Case::new(
            "any command refuses a cell whose place spot is off the table",
            &["--config", "{tmp}/cell.toml", "plan"],
            1,
            "cell.toml: key `place.x_cm`",
        )
        .setup(place_far_off),
        Case::new(
            "config check of a nan value",
            &["config", "check", "{tmp}/cell.toml"],
            1,
            "key `table.base_x_cm`: must be a finite number",
        )
        .setup(nan_key),
        Case::new(
            "config check of a TOML syntax error",
            &["config", "check", "{tmp}/cell.toml"],
            1,
            "TOML syntax",
        )
        .setup(syntax_error),
        Case::new(
            "config check of an unknown key",
            &["config", "check", "{tmp}/cell.toml"],
            1,
            "forarm_length",
        )
        .setup(unknown_key),
    ]
}

//! Stage two of the cell configuration: each section of a raw cell file
//! checked on its own and put in the units the rest of pickcell uses, then
//! the checks that take more than one section (the place spot on the table
//! and in reach).

use std::path::{Path, PathBuf};

use super::{
    CameraConfig, CameraSource, CellConfig, Check, ConfigError, CycleConfig, FingerMarker,
    Geometry, GraspConfig, JointLimits, Keepout, LocalizerConfig, LocalizerKind,
    MARKER_CHROMA_APART, MOTOR_NAMES, MarkerConfig, MotorModelConfig, MotorRate, ObjectClass,
    PickPolicy, SerialConfig, TableToBase, Workspace, raw,
};

/// Stage two: raw structs -> checked config with units, one section at a
/// time, then the checks that take more than one section.
pub fn validate(raw: raw::Cell, file: &Path) -> Result<CellConfig, ConfigError> {
    let c = Check { file };
    let geometry = geometry(&c, &raw)?;
    let limits = limits(&c, &raw, &geometry)?;
    let motors = motors(&c, &raw)?;
    let table = table(&c, &raw)?;
    let workspace = workspace(&c, &raw)?;
    let home = home(&c, &raw, &limits)?;
    let grasp = grasp(&c, &raw)?;
    let place_cm = place_cm(&c, &raw)?;
    let cycle = cycle(&c, &raw)?;
    let classes = classes(&c, &raw, &grasp, &limits)?;
    let serial = serial(&c, &raw)?;
    let camera = camera(&c, &raw)?;
    let marker = marker(&c, &raw)?;
    let localizer = localizer(&c, &raw)?;
    let cfg = CellConfig {
        source: file.to_path_buf(),
        geometry,
        limits,
        motors,
        table,
        workspace,
        home,
        grasp,
        place_cm,
        cycle,
        classes,
        serial,
        camera,
        marker,
        localizer,
    };
    check_place_on_table(&cfg, &c)?;
    check_place_reachable(&cfg, &c)?;
    Ok(cfg)
}

/// `[arm]`: the links' lengths and the gripper's opening.
fn geometry(c: &Check, raw: &raw::Cell) -> Result<Geometry, ConfigError> {
    let a = &raw.arm;
    let geometry = Geometry {
        shoulder_height_cm: c.non_negative("arm.shoulder_height_cm", a.shoulder_height_cm)?,
        shoulder_offset_cm: c.finite("arm.shoulder_offset_cm", a.shoulder_offset_cm)?,
        upper_arm_cm: c.positive("arm.upper_arm_cm", a.upper_arm_cm)?,
        forearm_cm: c.positive("arm.forearm_cm", a.forearm_cm)?,
        gripper_cm: c.positive("arm.gripper_cm", a.gripper_cm)?,
        gripper_max_open_cm: c.positive("arm.gripper_max_open_cm", a.gripper_max_open_cm)?,
    };
    Ok(geometry)
}

/// `[joints]`: the joint limits, the gripper's within its opening.
fn limits(c: &Check, raw: &raw::Cell, geometry: &Geometry) -> Result<JointLimits, ConfigError> {
    let j = &raw.joints;
    let limits = JointLimits {
        rotary_rad: [
            c.deg_range("joints.base_deg", j.base_deg, 360.0)?,
            c.deg_range("joints.shoulder_deg", j.shoulder_deg, 360.0)?,
            c.deg_range("joints.elbow_deg", j.elbow_deg, 360.0)?,
            c.deg_range("joints.wrist_deg", j.wrist_deg, 360.0)?,
        ],
        gripper_cm: c.range("joints.gripper_cm", j.gripper_cm)?,
    };
    if limits.gripper_cm.min < 0.0 || limits.gripper_cm.max > geometry.gripper_max_open_cm {
        return Err(c.err(
            "joints.gripper_cm",
            format!(
                "must lie within [0, arm.gripper_max_open_cm = {}]",
                geometry.gripper_max_open_cm
            ),
        ));
    }
    Ok(limits)
}

/// `[motors]`: rates, lags and backlash in the units the planner uses.
fn motors(c: &Check, raw: &raw::Cell) -> Result<MotorModelConfig, ConfigError> {
    let m = &raw.motors;
    let start_lag_ms = c.within("motors.start_lag_ms", m.start_lag_ms, 0.0, 2000.0)?;
    let lag = |name: &str, v: Option<f64>| -> Result<f64, ConfigError> {
        match v {
            Some(v) => c.within(&format!("motors.{name}.lag_ms"), v, 0.0, 2000.0),
            None => Ok(start_lag_ms),
        }
    };
    let joint_rate = |name: &str, jm: &raw::JointMotor| -> Result<MotorRate, ConfigError> {
        Ok(MotorRate {
            lag_ms: lag(name, jm.lag_ms)?,
            up_per_s: c
                .positive(&format!("motors.{name}.up_deg_s"), jm.up_deg_s)?
                .to_radians(),
            down_per_s: c
                .positive(&format!("motors.{name}.down_deg_s"), jm.down_deg_s)?
                .to_radians(),
            backlash: c
                .within(
                    &format!("motors.{name}.backlash_deg"),
                    jm.backlash_deg,
                    0.0,
                    45.0,
                )?
                .to_radians(),
        })
    };
    let motors = MotorModelConfig {
        rates: [
            joint_rate("base", &m.base)?,
            joint_rate("shoulder", &m.shoulder)?,
            joint_rate("elbow", &m.elbow)?,
            joint_rate("wrist", &m.wrist)?,
            MotorRate {
                up_per_s: c.positive("motors.gripper.open_cm_s", m.gripper.open_cm_s)?,
                down_per_s: c.positive("motors.gripper.close_cm_s", m.gripper.close_cm_s)?,
                backlash: 0.0,
                lag_ms: lag("gripper", m.gripper.lag_ms)?,
            },
        ],
        start_lag_ms,
        max_move_ms: m.max_move_ms,
        split_long_moves: m.split_long_moves,
    };
    if motors.max_move_ms == 0 || motors.max_move_ms > 60_000 {
        return Err(c.err(
            "motors.max_move_ms",
            format!("must be within [1, 60000], got {}", motors.max_move_ms),
        ));
    }
    if (motors.max_move_ms as f64) <= motors.start_lag_ms {
        return Err(c.err(
            "motors.max_move_ms",
            "must be longer than motors.start_lag_ms, or no move can make progress",
        ));
    }
    for (i, r) in motors.rates.iter().enumerate() {
        if (motors.max_move_ms as f64) <= r.lag_ms {
            return Err(c.err(
                &format!("motors.{}.lag_ms", MOTOR_NAMES[i]),
                "must be shorter than motors.max_move_ms, or no move can make progress",
            ));
        }
    }
    Ok(motors)
}

/// `[table]`: where the arm's base stands in the table frame.
fn table(c: &Check, raw: &raw::Cell) -> Result<TableToBase, ConfigError> {
    let t = &raw.table;
    let table = TableToBase {
        base_x_cm: c.finite("table.base_x_cm", t.base_x_cm)?,
        base_y_cm: c.finite("table.base_y_cm", t.base_y_cm)?,
        base_yaw_rad: c
            .within("table.base_yaw_deg", t.base_yaw_deg, -360.0, 360.0)?
            .to_radians(),
    };
    Ok(table)
}

/// `[workspace]`: the area parts may be picked in, and the keep-outs.
fn workspace(c: &Check, raw: &raw::Cell) -> Result<Workspace, ConfigError> {
    let w = &raw.workspace;
    let mut keepout = Vec::new();
    for (i, k) in w.keepout.iter().enumerate() {
        let key = |f: &str| format!("workspace.keepout[{i}].{f}");
        if k.name.trim().is_empty() {
            return Err(c.err(&key("name"), "must not be empty"));
        }
        keepout.push(Keepout {
            name: k.name.clone(),
            x_cm: c.range(&key("x_cm"), k.x_cm)?,
            y_cm: c.range(&key("y_cm"), k.y_cm)?,
            z_cm: c.range(&key("z_cm"), k.z_cm)?,
        });
    }
    let workspace = Workspace {
        x_cm: c.range("workspace.x_cm", w.x_cm)?,
        y_cm: c.range("workspace.y_cm", w.y_cm)?,
        keepout,
    };
    Ok(workspace)
}

/// `[home]`: the home pose, within the joint limits.
fn home(
    c: &Check,
    raw: &raw::Cell,
    limits: &JointLimits,
) -> Result<crate::arm::Joints, ConfigError> {
    let h = &raw.home;
    let home = crate::arm::Joints {
        base_rad: c.finite("home.base_deg", h.base_deg)?.to_radians(),
        shoulder_rad: c.finite("home.shoulder_deg", h.shoulder_deg)?.to_radians(),
        elbow_rad: c.finite("home.elbow_deg", h.elbow_deg)?.to_radians(),
        wrist_rad: c.finite("home.wrist_deg", h.wrist_deg)?.to_radians(),
        gripper_cm: c.finite("home.gripper_cm", h.gripper_cm)?,
    };
    let home_deg = [h.base_deg, h.shoulder_deg, h.elbow_deg, h.wrist_deg];
    for (i, key) in ["base_deg", "shoulder_deg", "elbow_deg", "wrist_deg"]
        .iter()
        .enumerate()
    {
        let r = limits.rotary_rad[i];
        if !r.contains(home_deg[i].to_radians()) {
            return Err(c.err(
                &format!("home.{key}"),
                format!(
                    "{} is outside joints.{key} [{:.1}, {:.1}]",
                    home_deg[i],
                    r.min.to_degrees(),
                    r.max.to_degrees()
                ),
            ));
        }
    }
    if !limits.gripper_cm.contains(h.gripper_cm) {
        return Err(c.err(
            "home.gripper_cm",
            format!(
                "{} is outside joints.gripper_cm [{}, {}]",
                h.gripper_cm, limits.gripper_cm.min, limits.gripper_cm.max
            ),
        ));
    }
    Ok(home)
}

/// `[grasp]`: how a grasp is planned.
fn grasp(c: &Check, raw: &raw::Cell) -> Result<GraspConfig, ConfigError> {
    let g = &raw.grasp;
    let grasp = GraspConfig {
        approach_height_cm: c.within(
            "grasp.approach_height_cm",
            g.approach_height_cm,
            0.0,
            30.0,
        )?,
        grip_margin_cm: c.within("grasp.grip_margin_cm", g.grip_margin_cm, 0.0, 4.5)?,
        open_extra_cm: c.within("grasp.open_extra_cm", g.open_extra_cm, 0.0, 4.5)?,
        grip_height_cm: c.within(
            "grasp.grip_height_cm",
            g.grip_height_cm,
            -crate::arm::kinematics::MAX_PRESS_CM,
            10.0,
        )?,
        angle_tolerance_rad: c
            .within(
                "grasp.angle_tolerance_deg",
                g.angle_tolerance_deg,
                0.0,
                90.0,
            )?
            .to_radians(),
        pitch_preferred_rad: c
            .within(
                "grasp.pitch_preferred_deg",
                g.pitch_preferred_deg,
                -90.0,
                0.0,
            )?
            .to_radians(),
        pitch_relax_rad: c
            .within("grasp.pitch_relax_deg", g.pitch_relax_deg, 0.0, 90.0)?
            .to_radians(),
    };
    Ok(grasp)
}

/// `[place]`: the place spot (checked against the table and reach later).
fn place_cm(c: &Check, raw: &raw::Cell) -> Result<[f64; 2], ConfigError> {
    let place_cm = [
        c.finite("place.x_cm", raw.place.x_cm)?,
        c.finite("place.y_cm", raw.place.y_cm)?,
    ];
    Ok(place_cm)
}

/// `[cell]`: the pick policy and the confirmation distances.
fn cycle(c: &Check, raw: &raw::Cell) -> Result<CycleConfig, ConfigError> {
    let cy = &raw.cell;
    let cycle = CycleConfig {
        policy: match cy.policy.as_str() {
            "nearest" => PickPolicy::Nearest,
            "class" => PickPolicy::Class,
            "order" => PickPolicy::Order,
            "quickest" => PickPolicy::Quickest,
            other => {
                return Err(c.err(
                    "cell.policy",
                    format!("must be `nearest`, `class`, `order` or `quickest`, got `{other}`"),
                ));
            }
        },
        place_zone_cm: c.within("cell.place_zone_cm", cy.place_zone_cm, 0.0, 30.0)?,
        pick_confirm_cm: c.within("cell.pick_confirm_cm", cy.pick_confirm_cm, 0.1, 10.0)?,
        place_confirm_cm: c.within("cell.place_confirm_cm", cy.place_confirm_cm, 0.1, 10.0)?,
        base_same_side_deg: c.within(
            "cell.base_same_side_deg",
            cy.base_same_side_deg,
            0.0,
            20.0,
        )?,
    };
    Ok(cycle)
}

/// `[[classes]]`: the parts, each gripped within the gripper's opening.
fn classes(
    c: &Check,
    raw: &raw::Cell,
    grasp: &GraspConfig,
    limits: &JointLimits,
) -> Result<Vec<ObjectClass>, ConfigError> {
    if raw.classes.is_empty() {
        return Err(c.err("classes", "at least one object class is needed"));
    }
    let mut classes: Vec<ObjectClass> = Vec::new();
    for (i, k) in raw.classes.iter().enumerate() {
        let key = |f: &str| format!("classes[{i}].{f}");
        if k.name.trim().is_empty() || k.name.contains(char::is_whitespace) {
            return Err(c.err(&key("name"), "must be a non-empty word without spaces"));
        }
        if classes.iter().any(|o| o.name == k.name) {
            return Err(c.err(&key("name"), format!("class `{}` is defined twice", k.name)));
        }
        let length_cm = c.positive(&key("length_cm"), k.length_cm)?;
        let width_cm = c.positive(&key("width_cm"), k.width_cm)?;
        if width_cm > length_cm {
            return Err(c.err(
                &key("width_cm"),
                format!("width {width_cm} is greater than length {length_cm} (long axis first)"),
            ));
        }
        let grip_width_cm = c.positive(&key("grip_width_cm"), k.grip_width_cm)?;
        if grip_width_cm + grasp.grip_margin_cm > limits.gripper_cm.max {
            return Err(c.err(
                &key("grip_width_cm"),
                format!(
                    "{grip_width_cm} + grasp.grip_margin_cm does not fit the gripper's {} cm opening",
                    limits.gripper_cm.max
                ),
            ));
        }
        let sym = c.finite(&key("symmetry_deg"), k.symmetry_deg)?;
        if ![90.0, 180.0, 360.0].contains(&sym) {
            return Err(c.err(
                &key("symmetry_deg"),
                format!("must be 90, 180 or 360, got {sym}"),
            ));
        }
        classes.push(ObjectClass {
            name: k.name.clone(),
            length_cm,
            width_cm,
            height_cm: c.positive(&key("height_cm"), k.height_cm)?,
            grip_width_cm,
            symmetry_rad: sym.to_radians(),
            colour: k.colour,
        });
    }
    Ok(classes)
}

/// `[serial]`: the port and the link's timing.
fn serial(c: &Check, raw: &raw::Cell) -> Result<SerialConfig, ConfigError> {
    let s = &raw.serial;
    if s.port.trim().is_empty() {
        return Err(c.err("serial.port", "must not be empty"));
    }
    if !(1200..=4_000_000).contains(&s.baud) {
        return Err(c.err(
            "serial.baud",
            format!("must be within [1200, 4000000], got {}", s.baud),
        ));
    }
    if s.response_timeout_ms == 0 || s.response_timeout_ms > 10_000 {
        return Err(c.err(
            "serial.response_timeout_ms",
            format!("must be within [1, 10000], got {}", s.response_timeout_ms),
        ));
    }
    if s.retries > 50 {
        return Err(c.err(
            "serial.retries",
            format!("must be at most 50, got {}", s.retries),
        ));
    }
    let serial = SerialConfig {
        port: s.port.clone(),
        baud: s.baud,
        response_timeout_ms: s.response_timeout_ms,
        retries: s.retries,
        done_timeout_margin_ms: s.done_timeout_margin_ms,
    };
    Ok(serial)
}

/// `[camera]`: the source, resolution and calibration files.
fn camera(c: &Check, raw: &raw::Cell) -> Result<CameraConfig, ConfigError> {
    let cam = &raw.camera;
    let source = match cam.source.as_str() {
        "sim" => CameraSource::Sim,
        s if !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit()) => {
            CameraSource::Index(s.parse().map_err(|_| c.err("camera.source", "bad index"))?)
        }
        "" => return Err(c.err("camera.source", "must be `sim`, an index or a device path")),
        s => CameraSource::Path(PathBuf::from(s)),
    };
    if cam.width_px == 0 || cam.height_px == 0 || cam.width_px > 8192 || cam.height_px > 8192 {
        return Err(c.err(
            "camera.width_px",
            format!(
                "resolution {}x{} is not a camera resolution",
                cam.width_px, cam.height_px
            ),
        ));
    }
    let camera = CameraConfig {
        source,
        width_px: cam.width_px,
        height_px: cam.height_px,
        calibration: PathBuf::from(&cam.calibration),
        table_calibration: PathBuf::from(&cam.table_calibration),
    };
    Ok(camera)
}

/// `[marker]`: the balls on the arm, saturated and told apart.
fn marker(c: &Check, raw: &raw::Cell) -> Result<MarkerConfig, ConfigError> {
    let m = &raw.marker;
    if m.servo_steps > 10 {
        return Err(c.err(
            "marker.servo_steps",
            format!("must be at most 10, got {}", m.servo_steps),
        ));
    }
    let marker = MarkerConfig {
        colour: m.colour,
        radius_cm: c.within("marker.radius_cm", m.radius_cm, 0.2, 5.0)?,
        offset_cm: c.within("marker.offset_cm", m.offset_cm, 0.0, 10.0)?,
        search_px: c.within("marker.search_px", m.search_px, 5.0, 2000.0)?,
        servo_steps: m.servo_steps,
        servo_tolerance_cm: c.within(
            "marker.servo_tolerance_cm",
            m.servo_tolerance_cm,
            0.01,
            5.0,
        )?,
        finger: match (m.finger_colour, m.finger_radius_cm) {
            (None, None) => None,
            (None, Some(_)) => {
                return Err(c.err(
                    "marker.finger_radius_cm",
                    "is set but marker.finger_colour is not: set both, or neither when no finger marker is fitted",
                ));
            }
            (Some(colour), r) => Some(FingerMarker {
                colour,
                radius_cm: c.within("marker.finger_radius_cm", r.unwrap_or(0.5), 0.2, 2.0)?,
            }),
        },
    };
    let saturated = |key: &str, colour: [u8; 3]| {
        let [r, g, b] = colour.map(f64::from);
        let sum = r + g + b;
        let spread = r.max(g).max(b) - r.min(g).min(b);
        if sum < 150.0 || spread < 100.0 {
            return Err(c.err(
                key,
                format!(
                    "{colour:?} is too dark or too grey to be told from the table and the parts: use a saturated colour"
                ),
            ));
        }
        Ok(())
    };
    saturated("marker.colour", m.colour)?;
    if let Some(f) = marker.finger {
        saturated("marker.finger_colour", f.colour)?;
        if crate::domain::chroma_distance(m.colour, f.colour) < MARKER_CHROMA_APART {
            return Err(c.err(
                "marker.finger_colour",
                format!(
                    "{:?} is too close to marker.colour {:?} to tell the two balls apart: use another hue",
                    f.colour, m.colour
                ),
            ));
        }
    }
    Ok(marker)
}

/// `[localizer]`: which localizer, and its settings.
fn localizer(c: &Check, raw: &raw::Cell) -> Result<LocalizerConfig, ConfigError> {
    let l = &raw.localizer;
    let kind = match l.kind.as_str() {
        "sift" => LocalizerKind::Sift,
        "unet" => LocalizerKind::Unet,
        other => {
            return Err(c.err(
                "localizer.kind",
                format!("must be `sift` or `unet`, got `{other}`"),
            ));
        }
    };
    let localizer = LocalizerConfig {
        kind,
        sift_ratio: c.within("localizer.sift_ratio", l.sift_ratio, 0.1, 1.0)?,
        sift_min_inliers: l.sift_min_inliers,
        sift_models: PathBuf::from(&l.sift_models),
        unet_model: PathBuf::from(&l.unet_model),
        unet_threads: l.unet_threads,
        onnxruntime: PathBuf::from(&l.onnxruntime),
        unet_refine: l.unet_refine,
        refine_erode_px: l.refine_erode_px.unwrap_or(1),
        refine_reject_below: match l.refine_reject_below {
            Some(v) => c.within("localizer.refine_reject_below", v, 0.0, 0.8)?,
            None => 0.0,
        },
        refine_from_end: l.refine_from_end,
        refine_max_shift_px: l
            .refine_max_shift_px
            .map(|v| c.within("localizer.refine_max_shift_px", v, 0.25, 20.0))
            .transpose()?,
        refine_max_turn_deg: l
            .refine_max_turn_deg
            .map(|v| c.within("localizer.refine_max_turn_deg", v, 0.25, 45.0))
            .transpose()?,
        lone_circles: l
            .lone_circles
            .map(|v| c.within("localizer.lone_circles", v, 0.05, 1.0))
            .transpose()?,
    };
    if localizer.refine_erode_px > 10 {
        return Err(c.err(
            "localizer.refine_erode_px",
            "must be within [0, 10] px (snapshot parts are a few tens of px wide)",
        ));
    }
    if localizer.sift_min_inliers < 4 {
        return Err(c.err(
            "localizer.sift_min_inliers",
            "must be at least 4 (a homography needs four points)",
        ));
    }
    if localizer.unet_threads == 0 || localizer.unet_threads > 64 {
        return Err(c.err("localizer.unet_threads", "must be within [1, 64]"));
    }
    Ok(localizer)
}

/// The place spot lies on the table: within `workspace`, the part of the
/// table the camera sees (a place spot off it can never be confirmed).
fn check_place_on_table(cfg: &CellConfig, c: &Check) -> Result<(), ConfigError> {
    let ws = &cfg.workspace;
    for (i, (axis, r)) in [("x_cm", ws.x_cm), ("y_cm", ws.y_cm)]
        .into_iter()
        .enumerate()
    {
        let v = cfg.place_cm[i];
        if !r.contains(v) {
            return Err(c.err(
                &format!("place.{axis}"),
                format!(
                    "{v}: the place spot is off the table (workspace.{axis} is {}..{} cm)",
                    r.min, r.max
                ),
            ));
        }
    }
    Ok(())
}

/// The arm reaches the place spot for every class, at the heights the cycle
/// places at (`GraspPlanner::plan_place`: the release height and the
/// approach above it).
fn check_place_reachable(cfg: &CellConfig, c: &Check) -> Result<(), ConfigError> {
    let planner = crate::arm::grasp::GraspPlanner::from_config(cfg);
    for class in &cfg.classes {
        if let Err(e) = planner.plan_place(class) {
            return Err(c.err(
                "place",
                format!(
                    "the arm cannot reach the place spot ({}, {}) cm with a `{}`: {e}",
                    cfg.place_cm[0], cfg.place_cm[1], class.name
                ),
            ));
        }
    }
    Ok(())
}

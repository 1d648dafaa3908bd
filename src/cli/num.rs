//! Value parsers for numeric flags: negative numbers reach them (the flags
//! take `allow_negative_numbers`), and each refuses what cannot work with a
//! reason; clap names the flag. Shared by every command.

fn number(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    if !v.is_finite() {
        return Err(format!("`{s}` is not a finite number"));
    }
    Ok(v)
}

fn whole(s: &str, what: &str) -> Result<i128, String> {
    s.trim()
        .parse::<i128>()
        .map_err(|_| format!("`{s}` is not a whole number ({what})"))
}

/// Any finite number (NaN and infinities refused).
pub fn finite(s: &str) -> Result<f64, String> {
    number(s)
}

/// A finite number above 0 (a length, a radius).
pub fn positive(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(format!("must be more than 0, got {v}"))
    }
}

#[cfg(feature = "sim")]
/// A finite number of 0 or more (a noise level, a blur).
pub fn non_negative(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v >= 0.0 {
        Ok(v)
    } else {
        Err(format!("cannot be negative, got {v}"))
    }
}

/// A fraction in (0, 1].
pub fn fraction(s: &str) -> Result<f64, String> {
    let v = number(s)?;
    if v > 0.0 && v <= 1.0 {
        Ok(v)
    } else {
        Err(format!("must be more than 0 and at most 1, got {v}"))
    }
}

/// A count of things, 0 or more.
pub fn count(s: &str) -> Result<usize, String> {
    let v = whole(s, "a count")?;
    if v < 0 {
        return Err(format!("a count cannot be negative, got {v}"));
    }
    usize::try_from(v).map_err(|_| format!("{v} is too large"))
}

/// A count of things, at least 1.
pub fn positive_count(s: &str) -> Result<usize, String> {
    let v = count(s)?;
    if v == 0 {
        return Err("must be at least 1".into());
    }
    Ok(v)
}

/// A size in pixels, at least 1 and at most 16384.
pub fn side_px(s: &str) -> Result<u32, String> {
    let v = whole(s, "pixels")?;
    if !(1..=16_384).contains(&v) {
        return Err(format!("must be within [1, 16384] px, got {v}"));
    }
    Ok(v as u32)
}

#[cfg(feature = "sim")]
/// A seed: a whole number of 0 or more.
pub fn seed(s: &str) -> Result<u64, String> {
    let v = whole(s, "a seed")?;
    if v < 0 {
        return Err(format!("a seed is 0 or more, got {v}"));
    }
    u64::try_from(v).map_err(|_| format!("{v} is too large for a seed"))
}

/// Lowe's ratio of SIFT matching, in (0, 1].
pub fn ratio(s: &str) -> Result<f64, String> {
    fraction(s)
}

/// Fewest inliers of a SIFT match: at least 4 (a homography needs four points).
pub fn min_inliers(s: &str) -> Result<usize, String> {
    let v = count(s)?;
    if v < 4 {
        return Err(format!(
            "must be at least 4 (a homography needs four points), got {v}"
        ));
    }
    Ok(v)
}

#[cfg(feature = "sim")]
/// A simulation speed: a number in (0, [`super::MAX_SIM_SPEED`]].
pub fn sim_speed(s: &str) -> Result<f64, String> {
    let v: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("`{s}` is not a number"))?;
    super::check_sim_speed(v, "the speed").map_err(|e| e.to_string())?;
    Ok(v)
}

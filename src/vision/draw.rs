//! Pictures of detections: the pose every localizer reports, drawn alike.

use opencv::core::{Mat, MatTraitConst, Point, Scalar};
use opencv::imgproc;

use crate::vision::{Detection, VisionError};

fn pt(p: [f64; 2]) -> Point {
    Point::new(p[0].round() as i32, p[1].round() as i32)
}

/// Draw one detection's pose on `out`: a red cross on the centre, an arrow
/// 40 px along the angle, and `label` beside it (white on a dark outline).
pub fn pose(out: &mut Mat, d: &Detection, label: &str) -> Result<(), VisionError> {
    let cv = VisionError::cv;
    let c = d.center_px;
    let red = Scalar::new(0.0, 0.0, 255.0, 0.0);
    imgproc::draw_marker(
        out,
        pt(c),
        red,
        imgproc::MARKER_CROSS,
        14,
        2,
        imgproc::LINE_AA,
    )
    .map_err(cv("draw"))?;
    let a = d.angle_deg.to_radians();
    let len = 40.0;
    let e = [c[0] + len * a.cos(), c[1] - len * a.sin()];
    imgproc::arrowed_line(out, pt(c), pt(e), red, 2, imgproc::LINE_AA, 0, 0.2)
        .map_err(cv("draw"))?;
    let at = Point::new(c[0] as i32 + 8, c[1] as i32 - 8);
    for (colour, thickness) in [(Scalar::all(0.0), 3), (Scalar::all(255.0), 1)] {
        imgproc::put_text(
            out,
            label,
            at,
            imgproc::FONT_HERSHEY_SIMPLEX,
            0.45,
            colour,
            thickness,
            imgproc::LINE_AA,
            false,
        )
        .map_err(cv("draw"))?;
    }
    Ok(())
}

/// Draw detections on a copy of `image`: centre, axis, class, angle and how
/// the pose was found (`circles`, or `refined` by the snapshot alignment).
pub fn annotate(image: &Mat, dets: &[Detection]) -> Result<Mat, VisionError> {
    let mut out = image.try_clone().map_err(VisionError::cv("clone"))?;
    for d in dets {
        let label = format!("{} {:.1}deg {}", d.class, d.angle_deg, d.method.how());
        pose(&mut out, d, &label)?;
    }
    Ok(out)
}

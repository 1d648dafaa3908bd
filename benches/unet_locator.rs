//! The circle locator alone (decoding a 288x288 U-Net output into objects),
//! on rendered case-1 and case-2 targets of four objects with mild noise;
//! the network's share of a frame is timed by `pickcell bench-unet`.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pickcell::vision::circles::{LocatorParams, locate_circles};
use pickcell::vision::targets::{TargetCase, TargetObject, TargetSpec, render_target};

fn bench(c: &mut Criterion) {
    let colours = vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0]];
    let objs: Vec<TargetObject> = (0..4)
        .map(|i| {
            let (cu, cv) = (60.0 + 55.0 * i as f64, 80.0 + 40.0 * (i % 2) as f64);
            let a = 0.7 * i as f64;
            TargetObject {
                class: i,
                center_px: [cu, cv],
                end_px: [cu + 17.0 * a.cos(), cv + 17.0 * a.sin()],
            }
        })
        .collect();
    let mut g = c.benchmark_group("circle_locator_288");
    for case in [TargetCase::One, TargetCase::Two] {
        let spec = TargetSpec {
            case,
            big_radius_px: 6.0,
            small_radius_px: 3.5,
            end_fraction: 0.65,
        };
        let d = spec.circle_distance(17.0);
        let params = LocatorParams::new(spec, colours.clone(), vec![[0.7 * d, 1.3 * d]; 4]);
        let mut img = render_target(288, 288, &spec, &colours, &objs);
        for (i, x) in img.data.iter_mut().enumerate() {
            // deterministic +-0.02 ripple
            *x = (*x + 0.02 * ((i as f32 * 0.37).sin())).clamp(0.0, 1.0);
        }
        g.bench_function(format!("case{}", case.number()), |b| {
            b.iter(|| black_box(locate_circles(&img.view(), &params).expect("valid")))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

//! IK and FK throughput on the default cell: solves per second over a grid of
//! workspace targets (straight-down preferred, relaxation where needed).

use std::f64::consts::PI;
use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Point3;
use pickcell::arm::ArmModel;
use pickcell::config::CellConfig;

fn targets() -> Vec<Point3<f64>> {
    let mut v = Vec::new();
    for xi in 0..20 {
        for yi in 0..10 {
            v.push(Point3::new(
                2.0 + xi as f64 * 1.3,
                2.0 + yi as f64 * 1.6,
                1.0,
            ));
        }
    }
    v
}

fn bench(c: &mut Criterion) {
    let cfg = CellConfig::default_cell().expect("default cell");
    let m = ArmModel::from_config(&cfg);
    let pts = targets();
    let mut g = c.benchmark_group("kinematics");
    g.throughput(Throughput::Elements(pts.len() as u64));
    g.bench_function("ik_table_grid_200", |b| {
        b.iter(|| {
            let mut ok = 0;
            for p in &pts {
                if m.ik_table(black_box(*p), -PI / 2.0).is_ok() {
                    ok += 1;
                }
            }
            ok
        })
    });
    let seed = Point3::new(13.0, 10.0, 1.0);
    g.throughput(Throughput::Elements(1));
    g.bench_function("ik_table_13_10_straight_down", |b| {
        b.iter(|| m.ik_table(black_box(seed), -PI / 2.0))
    });
    let j = m.ik_table(seed, -PI / 2.0).expect("reachable").joints;
    g.bench_function("fk_table", |b| b.iter(|| m.fk_table(black_box(&j))));
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

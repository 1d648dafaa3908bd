//! The simulated camera's picture of the dry run's cell: four parts (the
//! scatter's default) on the default table, the arm at home, sensor noise,
//! one 640x480 frame per render (`cargo bench --bench sim_render`). The dry
//! run renders one at each look of the cell and, with `serve`, one for each
//! live picture.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use pickcell::config::CellConfig;
use pickcell::sim::camera::SimCamera;
use pickcell::sim::world::{ScatterOptions, World};
use rand::SeedableRng;

fn bench(c: &mut Criterion) {
    let cfg = CellConfig::default_cell().expect("default cell");
    let cam = SimCamera::for_cell(&cfg, 1).expect("camera");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let world = World::scatter(&cfg, &ScatterOptions::default(), &mut rng);
    let home = cfg.home;
    let mut g = c.benchmark_group("sim_camera");
    g.sample_size(30);
    let mut seed = 0u64;
    g.bench_function("render_640x480_four_parts_arm_at_home", |b| {
        b.iter(|| {
            seed += 1;
            cam.render(black_box(&world), Some(&home), seed)
                .expect("render")
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

//! CT extraction of a 512 × 512 × 300 synthetic head (0.4 × 0.4 × 0.7 mm, the analytic phantom of
//! `cranio::ct::synthetic`): the whole pipeline (skin + skull) on 2 threads beside 1 thread (the
//! baseline, also checked bit-identical), and the floor of the work: marching cubes of the raw
//! volume at the skin and bone thresholds with no voxel processing.
//!
//! Target (issue 8): ≤ 10 s for the whole extraction. Run: `cargo bench -p cranio --bench ct_extract`.

use cranio::ct::synthetic::synthetic_head;
use cranio::ct::{extract, ExtractOptions};
use cranio::marching_cubes::{marching_cubes, Grid};
use cranio_testkit::median_seconds;
use glam::DVec3;

const DIMS: [usize; 3] = [512, 512, 300];
const VOXEL_MM: [f64; 3] = [0.4, 0.4, 0.7];
const RUNS: usize = 3;

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

fn main() {
    let (one, two) = (pool(1), pool(2));
    let start = std::time::Instant::now();
    let volume = two.install(|| synthetic_head(DIMS, VOXEL_MM, [1.0, 1.0, 1.0]));
    println!(
        "volume {}×{}×{} ({:.1} M voxels) generated in {:.2} s",
        DIMS[0],
        DIMS[1],
        DIMS[2],
        volume.voxel_count() as f64 / 1e6,
        start.elapsed().as_secs_f64()
    );
    let options = ExtractOptions::default();
    let result = two
        .install(|| extract(&volume, &options))
        .expect("extraction");
    let r = &result.report;
    println!(
        "skin {} vertices (mask {:.2} s, surface {:.2} s); skull {} vertices (mask {:.2} s, surface {:.2} s)",
        r.skin.vertices,
        r.skin.seconds_mask,
        r.skin.seconds_surface,
        r.skull.vertices,
        r.skull.seconds_mask,
        r.skull.seconds_surface
    );
    let timing = two.install(|| median_seconds(RUNS, || extract(&volume, &options)));
    println!("extract, 2 threads: {timing}   (target ≤ 10 s)");
    let serial = one
        .install(|| extract(&volume, &options))
        .expect("extraction");
    assert_eq!(
        serial.skin.positions, result.skin.positions,
        "thread count changed the skin"
    );
    assert_eq!(
        serial.skull.faces, result.skull.faces,
        "thread count changed the skull"
    );
    let timing = one.install(|| median_seconds(1, || extract(&volume, &options)));
    println!("extract, 1 thread (baseline, identical output): {timing}");

    // Floor: marching cubes alone on the raw values (negated: tissue is high), both thresholds.
    let negated: Vec<f32> = volume.values.iter().map(|v| -v).collect();
    let grid = Grid::new(DVec3::ZERO, DVec3::ONE, DIMS, negated);
    let timing = two.install(|| {
        median_seconds(RUNS, || {
            (
                marching_cubes(&grid, -options.skin_threshold),
                marching_cubes(&grid, -options.bone_threshold),
            )
        })
    });
    println!("raw marching cubes at both thresholds (floor), 2 threads: {timing}");
}

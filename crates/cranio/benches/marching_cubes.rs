//! Marching cubes on a 256³ grid (sphere and torus SDFs): grid evaluation and extraction, on 2
//! threads beside 1 thread (the baseline) in the same run; then a weighted Umeyama fit on 100k points.
//!
//! Run: `cargo bench -p cranio --bench marching_cubes`.

use cranio::marching_cubes::{marching_cubes, Grid};
use cranio::mesh::topology::edge_manifold_report;
use cranio::procrustes::{fit_similarity, Similarity};
use cranio::rng::Rng;
use cranio_testkit::median_seconds;
use glam::{DMat3, DVec3};

const N: usize = 256;
const RUNS: usize = 7;

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
}

fn bench_surface(
    name: &str,
    f: &(dyn Fn(DVec3) -> f32 + Sync),
    pools: &[(usize, rayon::ThreadPool)],
) {
    let origin = DVec3::splat(-(N as f64 - 1.0) / 2.0);
    let evaluate = || Grid::from_fn(origin, DVec3::ONE, [N; 3], f);
    let grid = evaluate();
    let mesh = marching_cubes(&grid, 0.0);
    let report = edge_manifold_report(&mesh);
    println!(
        "{name} {N}³: {} vertices, {} faces, closed: {}",
        mesh.vertex_count(),
        mesh.face_count(),
        report.is_closed()
    );
    for (threads, pool) in pools {
        let timing = pool.install(|| median_seconds(RUNS, evaluate));
        println!("  grid evaluation, {threads} thread(s): {timing}");
    }
    for (threads, pool) in pools {
        let timing = pool.install(|| median_seconds(RUNS, || marching_cubes(&grid, 0.0)));
        println!("  marching cubes,  {threads} thread(s): {timing}");
    }
    // The floor: an iso level below every sample (no surface), i.e. one inside test per sample.
    let (_, pool) = &pools[0];
    let timing = pool.install(|| median_seconds(RUNS, || marching_cubes(&grid, -1e30)));
    println!("  no surface (floor), 1 thread: {timing}");
}

fn main() {
    let pools = [(1, pool(1)), (2, pool(2))];
    let sphere = |p: DVec3| (p.length() - 100.0) as f32;
    bench_surface("sphere r=100", &sphere, &pools);
    let torus = |p: DVec3| {
        let ring = (p.x * p.x + p.y * p.y).sqrt() - 80.0;
        ((ring * ring + p.z * p.z).sqrt() - 30.0) as f32
    };
    bench_surface("torus R=80 r=30", &torus, &pools);

    let n = 100_000;
    let mut rng = Rng::new(1);
    let truth = Similarity {
        scale: 1.7,
        rotation: DMat3::from_quat(rng.rotation()),
        translation: DVec3::new(10.0, -20.0, 30.0),
    };
    let source: Vec<DVec3> = (0..n)
        .map(|_| rng.in_box(DVec3::splat(-100.0), DVec3::splat(100.0)))
        .collect();
    let target: Vec<DVec3> = source
        .iter()
        .map(|&p| truth.apply(p) + 0.1 * rng.normal_vec3())
        .collect();
    let weights: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
    println!("weighted Umeyama similarity fit, {n} points:");
    for (threads, pool) in &pools {
        let timing = pool
            .install(|| median_seconds(21, || fit_similarity(&source, &target, Some(&weights))));
        println!("  {threads} thread(s): {timing}");
    }
}

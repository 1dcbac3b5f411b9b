//! Closest point on the 138k-triangle Bielefeld mean skull for 100k queries within 5 mm (DESIGN.md
//! "Targets": ≤ 0.15 s), beside brute force and parry3d; kd-tree nearest neighbours beside kiddo.
//!
//! `cargo bench -p cranio --bench closest_point`

use cranio::mesh::TriMesh;
use cranio::rng::Rng;
use cranio::shapes::torus;
use cranio::spatial::{closest_point_on_triangle, Bvh, KdTree};
use cranio::DVec3;
use cranio_testkit::{format_seconds, median_seconds, shared_data, Timing};
use parry3d::query::PointQuery;
use rayon::prelude::*;

const QUERIES: usize = 100_000;
const BRUTE_FORCE_QUERIES: usize = 1_000;
const MAX_OFFSET_MM: f64 = 5.0;

// ---------------------------------------------------------------------------------------------
// TEMPORARY loader until `cranio::io::read_mesh` lands (swap in when merging).
// OFF BINARY as written by the authors: "OFF BINARY\n", then little-endian (checked with a hex
// dump: the counts read 69122 / 138496) i32 #V #F #E, #V×3 f32, and per face i32 n + n i32.
fn load_skull() -> (TriMesh, &'static str) {
    let Some(path) = shared_data("bielefeld-mean/skull.off") else {
        return (
            synthetic_skull(),
            "synthetic bumpy torus (skull.off absent)",
        );
    };
    let bytes = std::fs::read(&path).expect("skull.off is readable");
    let body = &bytes[b"OFF BINARY\n".len()..];
    let word = |k: usize| <[u8; 4]>::try_from(&body[4 * k..4 * k + 4]).expect("4 bytes");
    let int = |k: usize| i32::from_le_bytes(word(k)) as usize;
    let (nv, nf) = (int(0), int(1));
    let positions = (0..nv)
        .map(|v| {
            let f = |j| f64::from(f32::from_le_bytes(word(3 + 3 * v + j)));
            DVec3::new(f(0), f(1), f(2))
        })
        .collect();
    let start = 3 + 3 * nv;
    let faces = (0..nf)
        .map(|f| {
            let k = start + 4 * f;
            assert_eq!(int(k), 3, "skull.off has only triangles");
            [int(k + 1) as u32, int(k + 2) as u32, int(k + 3) as u32]
        })
        .collect();
    (TriMesh::new(positions, faces), "Bielefeld mean skull")
}
// ---------------------------------------------------------------------------------------------

/// A ~138k-triangle bumpy closed surface of skull size (416×166×2 = 138,112 triangles).
fn synthetic_skull() -> TriMesh {
    let mut mesh = torus(DVec3::ZERO, 60.0, 25.0, 416, 166);
    let mut rng = Rng::new(1);
    for p in &mut mesh.positions {
        *p += 0.3 * rng.normal_vec3();
    }
    mesh
}

/// Points on the surface (uniform face, uniform barycentric) moved ≤ 5 mm in a random direction.
fn near_surface_queries(mesh: &TriMesh, count: usize, seed: u64) -> Vec<DVec3> {
    let mut rng = Rng::new(seed);
    (0..count)
        .map(|_| {
            let [a, b, c] = mesh.triangle(rng.below(mesh.face_count()));
            let (mut u, mut v) = (rng.uniform(), rng.uniform());
            if u + v > 1.0 {
                (u, v) = (1.0 - u, 1.0 - v);
            }
            let on_surface = a + u * (b - a) + v * (c - a);
            on_surface + rng.range(0.0, MAX_OFFSET_MM) * rng.unit_vec3()
        })
        .collect()
}

fn brute_force_distance(mesh: &TriMesh, p: DVec3) -> f64 {
    (0..mesh.face_count())
        .map(|f| {
            let [a, b, c] = mesh.triangle(f);
            p.distance_squared(closest_point_on_triangle(p, a, b, c).0)
        })
        .fold(f64::INFINITY, f64::min)
        .sqrt()
}

fn single_thread<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool")
        .install(f)
}

fn row(label: &str, t: Timing, baseline: Option<f64>) {
    let ratio = baseline.map_or(String::new(), |b| format!("  ({:.2}× ours)", t.median / b));
    println!("  {label:<58} {t}{ratio}");
}

/// CPU seconds used so far by all threads of this process (Linux `/proc/self/task/*/schedstat`,
/// nanosecond resolution); `None` elsewhere. On a shared, loaded machine wall time overstates the
/// cost, so key figures also print the CPU time of one run.
fn process_cpu_seconds() -> Option<f64> {
    let mut total = 0u64;
    for task in std::fs::read_dir("/proc/self/task").ok()? {
        let stat = std::fs::read_to_string(task.ok()?.path().join("schedstat")).ok()?;
        total += stat.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(total as f64 * 1e-9)
}

/// Prints the CPU time of one run of `f` and the wall time it implies on `threads` idle cores.
fn cpu_row<T>(label: &str, threads: usize, f: impl FnOnce() -> T) {
    let Some(before) = process_cpu_seconds() else {
        return;
    };
    std::hint::black_box(f());
    let Some(after) = process_cpu_seconds() else {
        return;
    };
    let cpu = after - before;
    println!(
        "  {label:<58} CPU {} → {} on {threads} idle core(s)",
        format_seconds(cpu),
        format_seconds(cpu / threads as f64)
    );
}

fn main() {
    let (mesh, source) = load_skull();
    println!(
        "closest point: {source}, {} vertices, {} triangles; {QUERIES} queries ≤ {MAX_OFFSET_MM} mm \
         off the surface; {} rayon threads",
        mesh.vertex_count(),
        mesh.face_count(),
        rayon::current_num_threads()
    );
    let queries = near_surface_queries(&mesh, QUERIES, 7);

    // --- BVH -----------------------------------------------------------------------------------
    let build = median_seconds(5, || Bvh::new(&mesh));
    row("BVH build", build, None);
    let bvh = Bvh::new(&mesh);
    let batched = median_seconds(9, || bvh.closest_points(&queries, None));
    row("BVH closest_points, batched (parallel)", batched, None);
    let batched_one = median_seconds(3, || single_thread(|| bvh.closest_points(&queries, None)));
    row(
        "BVH closest_points, batched, 1 thread",
        batched_one,
        Some(batched.median),
    );
    let plain_one = median_seconds(3, || {
        queries
            .iter()
            .map(|&p| bvh.closest_point(p))
            .collect::<Vec<_>>()
    });
    row(
        "BVH closest_point loop, 1 thread (no Morton sort/seed)",
        plain_one,
        Some(batched.median),
    );
    let plain_parallel = median_seconds(5, || {
        queries
            .par_iter()
            .map(|&p| bvh.closest_point(p))
            .collect::<Vec<_>>()
    });
    row(
        "BVH closest_point par_iter (no Morton sort/seed)",
        plain_parallel,
        Some(batched.median),
    );
    let within = median_seconds(5, || bvh.closest_points(&queries, Some(MAX_OFFSET_MM)));
    row(
        "BVH closest_points, max_distance 5 mm (parallel)",
        within,
        Some(batched.median),
    );
    let threads = rayon::current_num_threads();
    println!("  CPU time of one run (the machine is shared; wall time above includes waiting):");
    cpu_row("BVH build", 1, || Bvh::new(&mesh));
    cpu_row("BVH closest_points, batched (parallel)", threads, || {
        bvh.closest_points(&queries, None)
    });
    cpu_row("BVH closest_points, batched, 1 thread", 1, || {
        single_thread(|| bvh.closest_points(&queries, None))
    });
    println!(
        "  target ≤ 0.15 s for 100k queries (Open3D/Embree: 0.16 s): wall median {}",
        if batched.median <= 0.15 {
            "met"
        } else {
            "NOT met"
        }
    );

    let hits: Vec<f64> = bvh
        .closest_points(&queries, None)
        .into_iter()
        .map(|h| h.expect("mesh is not empty").distance)
        .collect();

    // --- brute force on a subset ---------------------------------------------------------------
    let subset = &queries[..BRUTE_FORCE_QUERIES];
    let brute = median_seconds(1, || {
        subset
            .par_iter()
            .map(|&p| brute_force_distance(&mesh, p))
            .collect::<Vec<_>>()
    });
    let brute_distances: Vec<f64> = subset
        .par_iter()
        .map(|&p| brute_force_distance(&mesh, p))
        .collect();
    let brute_error = brute_distances
        .iter()
        .zip(&hits)
        .map(|(b, h)| (b - h).abs())
        .fold(0.0, f64::max);
    let scale = (QUERIES / BRUTE_FORCE_QUERIES) as f64;
    let extrapolated = Timing {
        median: brute.median * scale,
        min: brute.min * scale,
        max: brute.max * scale,
        runs: brute.runs,
    };
    println!(
        "  brute force (parallel) on {BRUTE_FORCE_QUERIES} queries: {} → extrapolated ×{scale} \
         to {QUERIES}:",
        format_seconds(brute.median)
    );
    row(
        "brute force, extrapolated",
        extrapolated,
        Some(batched.median),
    );
    println!("  max |BVH − brute force| distance on the subset: {brute_error:.3e} mm");

    // --- parry3d (f32) ------------------------------------------------------------------------
    let vertices: Vec<parry3d::math::Vector> = mesh
        .positions
        .iter()
        .map(|p| parry3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32))
        .collect();
    let parry_build = median_seconds(3, || {
        parry3d::shape::TriMesh::new(vertices.clone(), mesh.faces.clone()).expect("valid mesh")
    });
    row(
        "parry3d TriMesh::new (its BVH)",
        parry_build,
        Some(build.median),
    );
    let parry_mesh =
        parry3d::shape::TriMesh::new(vertices.clone(), mesh.faces.clone()).expect("valid mesh");
    let parry_query = |p: &DVec3| {
        let q = parry3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32);
        let projection = parry_mesh.project_local_point(q, false);
        f64::from((projection.point - q).length())
    };
    let parry_parallel = median_seconds(5, || {
        queries.par_iter().map(parry_query).collect::<Vec<_>>()
    });
    row(
        "parry3d project_local_point, par_iter",
        parry_parallel,
        Some(batched.median),
    );
    let parry_one = median_seconds(3, || queries.iter().map(parry_query).collect::<Vec<_>>());
    row(
        "parry3d project_local_point, 1 thread",
        parry_one,
        Some(batched_one.median),
    );
    cpu_row("parry3d project_local_point, par_iter", threads, || {
        queries.par_iter().map(parry_query).collect::<Vec<_>>()
    });
    let parry_distances: Vec<f64> = queries.par_iter().map(parry_query).collect();
    let differences: Vec<f64> = parry_distances
        .iter()
        .zip(&hits)
        .map(|(a, b)| (a - b).abs())
        .collect();
    let parry_max = differences.iter().copied().fold(0.0, f64::max);
    let above = differences.iter().filter(|&&d| d > 1e-6).count();
    println!(
        "  max |parry3d − BVH| distance: {parry_max:.3e} mm ({above} of {QUERIES} above 1e-6 mm; \
         parry3d computes in f32)"
    );

    // --- kd-tree on the vertices --------------------------------------------------------------
    println!(
        "kd-tree: {} points, {QUERIES} nearest-neighbour queries",
        mesh.vertex_count()
    );
    let kd_build = median_seconds(5, || KdTree::new(&mesh.positions));
    row("KdTree::new", kd_build, None);
    let tree = KdTree::new(&mesh.positions);
    let kd_batch = median_seconds(9, || tree.nearest_batch(&queries));
    row("KdTree::nearest_batch (parallel)", kd_batch, None);
    let kd_one = median_seconds(3, || {
        queries.iter().map(|&p| tree.nearest(p)).collect::<Vec<_>>()
    });
    row(
        "KdTree::nearest loop, 1 thread",
        kd_one,
        Some(kd_batch.median),
    );

    cpu_row("KdTree::nearest_batch (parallel)", threads, || {
        tree.nearest_batch(&queries)
    });
    let arrays: Vec<[f64; 3]> = mesh.positions.iter().map(|p| p.to_array()).collect();
    let kiddo_build = median_seconds(5, || {
        kiddo::ImmutableKdTree::<f64, 3>::new_from_slice(&arrays).expect("kiddo builds")
    });
    row(
        "kiddo ImmutableKdTree::new_from_slice",
        kiddo_build,
        Some(kd_build.median),
    );
    let kiddo_tree = kiddo::ImmutableKdTree::<f64, 3>::new_from_slice(&arrays).expect("builds");
    let kiddo_query = |p: &DVec3| {
        let found = kiddo_tree
            .query(&p.to_array())
            .nearest_one::<kiddo::SquaredEuclidean<f64>>()
            .execute();
        (found.item, found.distance.sqrt())
    };
    let kiddo_parallel = median_seconds(9, || {
        queries.par_iter().map(kiddo_query).collect::<Vec<_>>()
    });
    row(
        "kiddo nearest_one, par_iter",
        kiddo_parallel,
        Some(kd_batch.median),
    );
    let kiddo_one = median_seconds(3, || queries.iter().map(kiddo_query).collect::<Vec<_>>());
    row(
        "kiddo nearest_one, 1 thread",
        kiddo_one,
        Some(kd_one.median),
    );
    cpu_row("kiddo nearest_one, par_iter", threads, || {
        queries.par_iter().map(kiddo_query).collect::<Vec<_>>()
    });
    let ours = tree.nearest_batch(&queries);
    let kiddo_max = queries
        .par_iter()
        .map(kiddo_query)
        .zip(ours.par_iter())
        .map(|((_, d), o)| (d - o.expect("tree is not empty").1).abs())
        .reduce(|| 0.0, f64::max);
    println!("  max |kiddo − ours| nearest distance: {kiddo_max:.3e} mm");
}

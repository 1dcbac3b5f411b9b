use super::*;
use crate::rng::Rng;

/// The neighbours of grid index `q` on a grid of `dims` (x fastest), with explicit bounds checks.
fn grid_neighbours(dims: [usize; 3], q: usize, connectivity: Connectivity) -> Vec<usize> {
    let [nx, ny, nz] = dims;
    let (i, j, k) = (
        (q % nx) as i64,
        ((q / nx) % ny) as i64,
        (q / (nx * ny)) as i64,
    );
    let mut neighbours = Vec::new();
    for dz in -1i64..=1 {
        for dy in -1i64..=1 {
            for dx in -1i64..=1 {
                let order = dx.abs() + dy.abs() + dz.abs();
                let is_neighbour = match connectivity {
                    Connectivity::Six => order == 1,
                    Connectivity::TwentySix => order >= 1,
                };
                let (x, y, z) = (i + dx, j + dy, k + dz);
                let is_inside = (0..nx as i64).contains(&x)
                    && (0..ny as i64).contains(&y)
                    && (0..nz as i64).contains(&z);
                if is_neighbour && is_inside {
                    neighbours.push(x as usize + nx * (y as usize + ny * z as usize));
                }
            }
        }
    }
    neighbours
}

/// Brute-force component sizes (sorted): repeated relaxation of labels to the minimum over
/// neighbours until nothing changes, on volume coordinates with explicit bounds checks.
fn brute_force_component_sizes(
    dims: [usize; 3],
    is_set: &[bool],
    connectivity: Connectivity,
) -> Vec<usize> {
    let mut label: Vec<usize> = (0..is_set.len()).collect();
    loop {
        let mut is_changed = false;
        for q in 0..is_set.len() {
            if !is_set[q] {
                continue;
            }
            for r in grid_neighbours(dims, q, connectivity) {
                if is_set[r] && label[r] < label[q] {
                    label[q] = label[r];
                    is_changed = true;
                }
            }
        }
        if !is_changed {
            break;
        }
    }
    let mut sizes = std::collections::BTreeMap::new();
    for (q, &l) in label.iter().enumerate() {
        if is_set[q] {
            *sizes.entry(l).or_insert(0usize) += 1;
        }
    }
    let mut sizes: Vec<usize> = sizes.into_values().collect();
    sizes.sort_unstable();
    sizes
}

#[test]
fn components_match_brute_force_for_both_connectivities() {
    let dims = [9, 7, 6];
    let mut rng = Rng::new(7);
    let is_set: Vec<bool> = (0..dims.iter().product::<usize>())
        .map(|_| rng.uniform() < 0.3)
        .collect();
    let mask = Mask::from_fn(dims, |q| is_set[q]);
    assert_eq!(mask.count(), is_set.iter().filter(|&&b| b).count());
    for connectivity in [Connectivity::Six, Connectivity::TwentySix] {
        let mut sizes: Vec<usize> = mask
            .components(connectivity)
            .iter()
            .map(|c| c.voxel_count)
            .collect();
        sizes.sort_unstable();
        assert_eq!(
            sizes,
            brute_force_component_sizes(dims, &is_set, connectivity),
            "{connectivity:?}"
        );
    }
    let mut largest = mask.clone();
    let (removed, _) = largest.keep_largest_component(Connectivity::Six).unwrap();
    let sizes = brute_force_component_sizes(dims, &is_set, Connectivity::Six);
    assert_eq!(removed, sizes.len() - 1);
    assert_eq!(largest.count(), *sizes.last().unwrap());
}

#[test]
fn diagonal_contact_joins_only_in_26_connectivity() {
    let dims = [4, 4, 4];
    let mask = Mask::from_fn(dims, |q| q == 0 || q == 1 + 4 * (1 + 4))
        .components(Connectivity::Six)
        .len();
    assert_eq!(mask, 2);
    let joined =
        Mask::from_fn(dims, |q| q == 0 || q == 1 + 4 * (1 + 4)).components(Connectivity::TwentySix);
    assert_eq!(joined.len(), 1);
    assert_eq!(joined[0].voxel_count, 2);
}

/// A hollow box: shell of thickness 1 around `inner`³ voxels, inside a volume of `inner + 4`.
fn hollow_box(inner: usize) -> ([usize; 3], Mask) {
    let n = inner + 4;
    let dims = [n, n, n];
    let mask = Mask::from_fn(dims, |q| {
        let c = [q % n, (q / n) % n, q / (n * n)];
        let is_in_box = c.iter().all(|&v| (1..=inner + 2).contains(&v));
        let is_inner = c.iter().all(|&v| (2..=inner + 1).contains(&v));
        is_in_box && !is_inner
    });
    (dims, mask)
}

#[test]
fn cavities_are_filled_up_to_their_size_limit_and_the_outside_never() {
    let (_, mask) = hollow_box(3);
    let shell = mask.count();
    let mut small_limit = mask.clone();
    assert_eq!(small_limit.fill_cavities(26), (0, 0));
    assert_eq!(small_limit.count(), shell);
    let mut all = mask.clone();
    assert_eq!(all.fill_cavities(usize::MAX), (1, 27));
    assert_eq!(all.count(), shell + 27);
    // Punch a hole: the cavity joins the outside and is never filled.
    let mut open = mask.clone();
    let punched = PAD + 3 + mask.dims[0] * ((PAD + 3) + mask.dims[1] * (PAD + 1));
    assert!(open.contains(punched));
    open.retain(|w| w != punched);
    assert_eq!(open.fill_cavities(usize::MAX), (0, 0));
}

#[test]
fn slice_hole_filling_closes_tubes_along_the_axis_only() {
    // A 7×7×7 block with a tube along z through its centre (x = y = 3).
    let n = 7;
    let dims = [n, n, n];
    let tube = |c: [usize; 3]| c[0] == 3 && c[1] == 3;
    let coordinates = |q: usize| [q % n, (q / n) % n, q / (n * n)];
    let block = Mask::from_fn(dims, |q| !tube(coordinates(q)));
    let mut along_z = block.clone();
    along_z.fill_slice_holes(2);
    assert_eq!(along_z.count(), n * n * n);
    let mut along_x = block.clone();
    along_x.fill_slice_holes(0);
    assert_eq!(
        along_x.count(),
        block.count(),
        "a tube crossing the slices is open in each"
    );
}

#[test]
fn morphology_uses_the_diamond_element() {
    let n = 9;
    let centre = 4 + n * (4 + n * 4);
    let mut point = Mask::from_fn([n, n, n], |q| q == centre);
    point.dilate(1);
    assert_eq!(point.count(), 7);
    point.dilate(1);
    assert_eq!(point.count(), 25);
    point.erode(1);
    assert_eq!(point.count(), 7);
    let mut cube = Mask::from_fn([n, n, n], |q| {
        let c = [q % n, (q / n) % n, q / (n * n)];
        c.iter().all(|&v| (2..=6).contains(&v))
    });
    cube.erode(1);
    assert_eq!(cube.count(), 27);
    assert_eq!(cube.bounding_box(), Some(([PAD + 3; 3], [PAD + 5; 3])));
}

#[test]
fn the_outside_reaches_around_a_solid_touching_the_volume_border() {
    // A slab filling the whole x-y extent at z = 2 splits the volume's air in two, but the
    // margin joins both sides: the outside is every background voxel.
    let n = 5;
    let mask = Mask::from_fn([n, n, n], |q| q / (n * n) == 2);
    let outside = mask.outside();
    let background_volume_voxels = (0..mask.len())
        .filter(|&w| {
            !mask.contains(w) && mask.coordinates(w).iter().all(|&c| c >= PAD && c < PAD + n)
        })
        .count();
    let outside_volume_voxels = (0..mask.len())
        .filter(|&w| {
            outside.contains(w) && mask.coordinates(w).iter().all(|&c| c >= PAD && c < PAD + n)
        })
        .count();
    assert_eq!(outside_volume_voxels, background_volume_voxels);
    assert_eq!(background_volume_voxels, 4 * n * n);
}

#[test]
fn morphology_matches_brute_force_city_block_balls() {
    check_morphology([9, 8, 7], 3, 0.2, &[1, 2, 3]);
    // Work rows of 134 voxels span three words of the bit-packed copies.
    check_morphology([130, 4, 3], 21, 0.08, &[1, 2, 5]);
}

/// Dilation and erosion of a random mask against brute-force city-block balls.
fn check_morphology(dims: [usize; 3], seed: u64, density: f64, radii: &[usize]) {
    let mut rng = Rng::new(seed);
    let is_set: Vec<bool> = (0..dims.iter().product::<usize>())
        .map(|_| rng.uniform() < density)
        .collect();
    let coordinates = |q: usize| {
        [
            q % dims[0],
            (q / dims[0]) % dims[1],
            q / (dims[0] * dims[1]),
        ]
    };
    let l1 = |a: [usize; 3], b: [i64; 3]| (0..3).map(|i| (a[i] as i64 - b[i]).abs()).sum::<i64>();
    for &radius in radii {
        let r = radius as i64;
        let mut dilated = Mask::from_fn(dims, |q| is_set[q]);
        dilated.dilate(radius);
        let expected: Vec<bool> = (0..is_set.len())
            .map(|q| {
                (0..is_set.len())
                    .any(|p| is_set[p] && l1(coordinates(q), coordinates(p).map(|c| c as i64)) <= r)
            })
            .collect();
        assert_eq!(
            dilated,
            Mask::from_fn(dims, |q| expected[q]),
            "dilate {radius}"
        );
        // Erosion: outside the volume is background.
        let mut eroded = Mask::from_fn(dims, |q| !is_set[q]);
        eroded.erode(radius);
        let expected: Vec<bool> = (0..is_set.len())
            .map(|q| {
                let c = coordinates(q);
                let near_border =
                    (0..3).any(|a| (c[a] as i64) < r || (dims[a] as i64 - 1 - c[a] as i64) < r);
                !is_set[q]
                    && !near_border
                    && !(0..is_set.len())
                        .any(|p| is_set[p] && l1(c, coordinates(p).map(|v| v as i64)) <= r)
            })
            .collect();
        assert_eq!(
            eroded,
            Mask::from_fn(dims, |q| expected[q]),
            "erode {radius}"
        );
    }
}

/// Plain breadth-first search over work-grid voxels equal to `class`, with explicit bounds
/// checks: the voxels reached from `seeds`.
fn bfs(mask: &Mask, class: u8, seeds: &[usize], connectivity: Connectivity) -> Vec<bool> {
    let mut is_reached = vec![false; mask.len()];
    let mut queue = std::collections::VecDeque::new();
    for &s in seeds {
        if mask.data[s] == class && !is_reached[s] {
            is_reached[s] = true;
            queue.push_back(s);
        }
    }
    while let Some(w) = queue.pop_front() {
        for next in grid_neighbours(mask.dims, w, connectivity) {
            if !is_reached[next] && mask.data[next] == class {
                is_reached[next] = true;
                queue.push_back(next);
            }
        }
    }
    is_reached
}

/// Components of `class` by [`bfs`], in order of their smallest index: (seed, voxels).
fn bfs_components(mask: &Mask, class: u8, connectivity: Connectivity) -> Vec<(usize, Vec<usize>)> {
    let mut is_seen = vec![false; mask.len()];
    let mut components = Vec::new();
    for seed in 0..mask.len() {
        if mask.data[seed] != class || is_seen[seed] {
            continue;
        }
        let reached = bfs(mask, class, &[seed], connectivity);
        let voxels: Vec<usize> = (0..mask.len()).filter(|&w| reached[w]).collect();
        for &w in &voxels {
            is_seen[w] = true;
        }
        components.push((seed, voxels));
    }
    components
}

fn is_volume_voxel(mask: &Mask, w: usize) -> bool {
    let c = mask.coordinates(w);
    (0..3).all(|a| c[a] >= PAD && c[a] < mask.dims[a] - PAD)
}

/// Random masks of several sizes and densities (fixed seeds): blobs from thresholded sums of
/// random values, so that components, cavities and tunnels of all sizes occur.
fn random_masks() -> Vec<Mask> {
    let mut masks = Vec::new();
    for (seed, dims, density) in [
        (11u64, [7usize, 6, 5], 0.5),
        (12, [12, 9, 8], 0.35),
        (13, [10, 11, 9], 0.6),
        (14, [16, 5, 7], 0.45),
        (15, [1, 8, 9], 0.5),
        (16, [9, 1, 6], 0.4),
    ] {
        let mut rng = Rng::new(seed);
        let is_set: Vec<bool> = (0..dims.iter().product::<usize>())
            .map(|_| rng.uniform() < density)
            .collect();
        masks.push(Mask::from_fn(dims, |q| is_set[q]));
    }
    masks
}

#[test]
fn run_labelling_matches_breadth_first_search_on_random_masks() {
    for mask in random_masks() {
        for connectivity in [Connectivity::Six, Connectivity::TwentySix] {
            let expected = bfs_components(&mask, FOREGROUND, connectivity);
            let found: Vec<(usize, usize)> = mask
                .components(connectivity)
                .iter()
                .map(|c| (c.seed, c.voxel_count))
                .collect();
            let wanted: Vec<(usize, usize)> = expected.iter().map(|(s, v)| (*s, v.len())).collect();
            assert_eq!(found, wanted, "{:?} {connectivity:?}", mask.dims);
            // Largest component: the first of the largest size.
            let mut largest = mask.clone();
            let removed = largest.keep_largest_component(connectivity);
            let best = expected
                .iter()
                .reduce(|a, b| if b.1.len() > a.1.len() { b } else { a });
            match best {
                None => assert_eq!(removed, None),
                Some((_, voxels)) => {
                    let total: usize = expected.iter().map(|(_, v)| v.len()).sum();
                    assert_eq!(
                        removed,
                        Some((expected.len() - 1, total - voxels.len())),
                        "{:?}",
                        mask.dims
                    );
                    let mut want = vec![false; mask.len()];
                    for &w in voxels {
                        want[w] = true;
                    }
                    assert!((0..mask.len()).all(|w| largest.contains(w) == want[w]));
                }
            }
        }
    }
}

#[test]
fn outside_cavities_and_reach_match_breadth_first_search_on_random_masks() {
    for mask in random_masks() {
        let margin = mask.dims[0] * mask.dims[1] + mask.dims[0] + 1;
        let outside = bfs(&mask, BACKGROUND, &[margin], Connectivity::Six);
        let found = mask.outside();
        for (w, &is_outside) in outside.iter().enumerate() {
            assert_eq!(
                found.contains(w),
                is_outside && is_volume_voxel(&mask, w),
                "{:?} outside at {w}",
                mask.dims
            );
        }
        // Cavities: every enclosed background region up to a size limit.
        let cavities: Vec<(usize, Vec<usize>)> =
            bfs_components(&mask, BACKGROUND, Connectivity::Six)
                .into_iter()
                .filter(|(seed, _)| !outside[*seed])
                .collect();
        for limit in [1, 3, usize::MAX] {
            let mut filled = mask.clone();
            let counts = filled.fill_cavities(limit);
            let mut want = mask.clone();
            let mut expected = (0, 0);
            for (_, voxels) in cavities.iter().filter(|(_, v)| v.len() <= limit) {
                expected = (expected.0 + 1, expected.1 + voxels.len());
                for &w in voxels {
                    want.data[w] = FOREGROUND;
                }
            }
            assert_eq!(counts, expected, "{:?} limit {limit}", mask.dims);
            assert_eq!(filled, want, "{:?} limit {limit}", mask.dims);
        }
        // Reach from a sparse set of seeds.
        let mut rng = Rng::new(mask.len() as u64);
        let is_seed: Vec<bool> = (0..mask.len()).map(|_| rng.uniform() < 0.05).collect();
        let seeds = Mask::from_work_fn(mask.dims.map(|n| n - 2 * PAD), |w| is_seed[w]);
        let seed_list: Vec<usize> = (0..mask.len()).filter(|&w| seeds.contains(w)).collect();
        let reached = bfs(&mask, FOREGROUND, &seed_list, Connectivity::Six);
        let found = mask.reachable_from(&seeds);
        assert!((0..mask.len()).all(|w| found.contains(w) == reached[w]));
    }
}

#[test]
fn slice_holes_match_breadth_first_search_on_random_masks() {
    for mask in random_masks() {
        for axis in 0..3 {
            let dims = mask.dims;
            let mut want = mask.clone();
            for s in PAD..dims[axis] - PAD {
                // The slice as its own mask: voxels outside the slice become wall, so a 6-BFS
                // from its margin is a 4-connected flood inside the slice.
                let mut slice = mask.clone();
                for w in 0..slice.len() {
                    if slice.coordinates(w)[axis] != s {
                        slice.data[w] = WALL;
                    }
                }
                let mut c = [1, 1, 1];
                c[axis] = s;
                let start = c[0] + dims[0] * (c[1] + dims[1] * c[2]);
                let reached = bfs(&slice, BACKGROUND, &[start], Connectivity::Six);
                for (w, &is_reached) in reached.iter().enumerate() {
                    if slice.data[w] == BACKGROUND && !is_reached {
                        want.data[w] = FOREGROUND;
                    }
                }
            }
            let mut found = mask.clone();
            found.fill_slice_holes(axis);
            assert_eq!(found, want, "{dims:?} axis {axis}");
        }
    }
}

use super::*;
use crate::rng::Rng;

/// Brute-force component sizes (sorted): repeated relaxation of labels to the minimum over
/// neighbours until nothing changes, on volume coordinates with explicit bounds checks.
fn brute_force_component_sizes(
    dims: [usize; 3],
    is_set: &[bool],
    connectivity: Connectivity,
) -> Vec<usize> {
    let [nx, ny, nz] = dims;
    let mut label: Vec<usize> = (0..is_set.len()).collect();
    loop {
        let mut is_changed = false;
        for k in 0..nz {
            for j in 0..ny {
                for i in 0..nx {
                    let q = i + nx * (j + ny * k);
                    if !is_set[q] {
                        continue;
                    }
                    for dz in -1i64..=1 {
                        for dy in -1i64..=1 {
                            for dx in -1i64..=1 {
                                let order = dx.abs() + dy.abs() + dz.abs();
                                let is_neighbour = match connectivity {
                                    Connectivity::Six => order == 1,
                                    Connectivity::TwentySix => order >= 1,
                                };
                                let (x, y, z) = (i as i64 + dx, j as i64 + dy, k as i64 + dz);
                                if !is_neighbour
                                    || x < 0
                                    || y < 0
                                    || z < 0
                                    || x >= nx as i64
                                    || y >= ny as i64
                                    || z >= nz as i64
                                {
                                    continue;
                                }
                                let r = x as usize + nx * (y as usize + ny * z as usize);
                                if is_set[r] && label[r] < label[q] {
                                    label[q] = label[r];
                                    is_changed = true;
                                }
                            }
                        }
                    }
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
        .filter(|&w| outside[w] && mask.coordinates(w).iter().all(|&c| c >= PAD && c < PAD + n))
        .count();
    assert_eq!(outside_volume_voxels, background_volume_voxels);
    assert_eq!(background_volume_voxels, 4 * n * n);
}

#[test]
fn morphology_matches_brute_force_city_block_balls() {
    let dims = [9, 8, 7];
    let mut rng = Rng::new(3);
    let is_set: Vec<bool> = (0..dims.iter().product::<usize>())
        .map(|_| rng.uniform() < 0.2)
        .collect();
    let coordinates = |q: usize| {
        [
            q % dims[0],
            (q / dims[0]) % dims[1],
            q / (dims[0] * dims[1]),
        ]
    };
    let l1 = |a: [usize; 3], b: [i64; 3]| (0..3).map(|i| (a[i] as i64 - b[i]).abs()).sum::<i64>();
    for radius in [1usize, 2, 3] {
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

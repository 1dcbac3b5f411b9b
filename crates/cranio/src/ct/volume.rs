//! [`Volume`]: a scalar 3-D image (CT intensities) on a regular voxel lattice with its
//! voxel-to-world affine.
//!
//! Voxel `(i, j, k)` is stored at `values[i + nx·(j + ny·k)]` (x fastest, the layout of NIfTI and
//! of [`crate::marching_cubes`]). Its centre is at `world_from_voxel * (i, j, k)` in RAS+ mm
//! (DESIGN.md "Units, frames").

use glam::{DAffine3, DVec3};

/// A scalar volume: `#nx·ny·nz` f32 values (Hounsfield units or raw scanner units) and the affine
/// mapping voxel indices to world RAS+ millimetres.
#[derive(Clone, Debug, PartialEq)]
pub struct Volume {
    /// `[nx, ny, nz]`, each ≥ 1.
    pub dims: [usize; 3],
    /// `#nx·ny·nz` intensities, x fastest.
    pub values: Vec<f32>,
    /// Voxel index → world RAS+ mm (voxel centres at integer indices).
    pub world_from_voxel: DAffine3,
}

impl Volume {
    /// A volume from its parts.
    ///
    /// # Panics
    /// If `values.len() != nx·ny·nz` (a caller bug).
    #[track_caller]
    pub fn new(dims: [usize; 3], values: Vec<f32>, world_from_voxel: DAffine3) -> Self {
        assert_eq!(
            values.len(),
            dims[0] * dims[1] * dims[2],
            "Volume::new: values length does not match dims {dims:?}"
        );
        Self {
            dims,
            values,
            world_from_voxel,
        }
    }

    /// A volume with `value(world position of the voxel centre)` at every voxel (tests, phantoms).
    pub fn from_fn(
        dims: [usize; 3],
        world_from_voxel: DAffine3,
        value: impl Fn(DVec3) -> f32 + Sync,
    ) -> Self {
        use rayon::prelude::*;
        let [nx, ny, _] = dims;
        let values = (0..dims[0] * dims[1] * dims[2])
            .into_par_iter()
            .map(|index| {
                let i = index % nx;
                let j = (index / nx) % ny;
                let k = index / (nx * ny);
                value(world_from_voxel.transform_point3(DVec3::new(i as f64, j as f64, k as f64)))
            })
            .collect();
        Self::new(dims, values, world_from_voxel)
    }

    pub fn voxel_count(&self) -> usize {
        self.values.len()
    }

    /// Linear index of voxel `(i, j, k)`.
    #[inline]
    pub fn index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    /// World position of the centre of voxel `(i, j, k)`.
    pub fn world_position(&self, i: usize, j: usize, k: usize) -> DVec3 {
        self.world_from_voxel
            .transform_point3(DVec3::new(i as f64, j as f64, k as f64))
    }

    /// Edge lengths of a voxel in mm: the norms of the affine's columns.
    pub fn voxel_size(&self) -> DVec3 {
        let m = self.world_from_voxel.matrix3;
        DVec3::new(m.x_axis.length(), m.y_axis.length(), m.z_axis.length())
    }

    /// True when the voxel-to-world matrix flips handedness (negative determinant); surfaces
    /// extracted in voxel space then need their triangles flipped to face outwards.
    pub fn is_left_handed(&self) -> bool {
        self.world_from_voxel.matrix3.determinant() < 0.0
    }

    /// The voxel axis (0, 1, 2) most aligned with world z (superior), and the sign of that
    /// alignment (+1 when increasing the index moves superiorly).
    pub fn superior_axis(&self) -> (usize, f64) {
        let m = self.world_from_voxel.matrix3;
        let z_of = |column: DVec3| column.z / column.length().max(f64::MIN_POSITIVE);
        let components = [z_of(m.x_axis), z_of(m.y_axis), z_of(m.z_axis)];
        let axis = (0..3)
            .max_by(|&a, &b| components[a].abs().total_cmp(&components[b].abs()))
            .unwrap_or(2);
        (axis, components[axis].signum())
    }

    /// Smallest and largest value (`(+∞, −∞)` for an empty volume; NaNs are ignored).
    pub fn value_range(&self) -> (f32, f32) {
        self.values
            .iter()
            .filter(|v| !v.is_nan())
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
                (lo.min(v), hi.max(v))
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DMat3;

    #[test]
    fn indexing_is_x_fastest_and_world_positions_follow_the_affine() {
        let affine = DAffine3::from_mat3_translation(
            DMat3::from_diagonal(DVec3::new(2.0, 3.0, -4.0)),
            DVec3::new(10.0, 20.0, 30.0),
        );
        let volume = Volume::from_fn([3, 4, 5], affine, |p| {
            (p.x + 10.0 * p.y + 100.0 * p.z) as f32
        });
        let index = volume.index(2, 1, 3);
        assert_eq!(index, 2 + 3 * (1 + 4 * 3));
        let p = volume.world_position(2, 1, 3);
        assert_eq!(p, DVec3::new(14.0, 23.0, 18.0));
        assert_eq!(
            volume.values[index],
            (p.x + 10.0 * p.y + 100.0 * p.z) as f32
        );
        assert_eq!(volume.voxel_size(), DVec3::new(2.0, 3.0, 4.0));
        assert!(volume.is_left_handed());
        assert_eq!(volume.superior_axis(), (2, -1.0));
    }
}

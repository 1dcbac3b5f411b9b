//! CT extraction (§3 of the paper): a head CT [`Volume`] → the outer-skin mesh and the cleaned
//! skull mesh.
//!
//! Paper: "cropping each CT to a volume of interest, extracting the skin surface and skull using
//! Marching Cubes and removing unwanted parts such as soft tissue structure (respiratory tract,
//! ear canal) in case of the skin surface and the spine or internal bone structures in case of
//! the skull".
//!
//! Entry point: [`extract`] (or [`extract_with_progress`]) with [`ExtractOptions`] →
//! [`Extraction`] (`skin`, `skull`, [`ExtractReport`]). Steps, all on binary masks of the padded
//! work grid ([`mask`]) before one marching-cubes run per tissue ([`surface`]):
//! - skin ([`skin`]): threshold (default −300 HU); fill air enclosed in axial slices (airway,
//!   sinuses); flood the outside air from the volume border with a probe that does not enter
//!   narrow openings (nostrils, ear canals); what the outside does not reach is the head; a
//!   morphological opening separates the head holder / table, of which the largest component is
//!   kept; surface; largest mesh component;
//! - skull ([`skull`]): threshold (default 300 HU); largest bone component (26-connected); cut
//!   off the spine ([`cut`]: automatic — the spine's axis and end read from the bone mask, not
//!   the header, a plane below the skull and the vertebral column above it — or a given
//!   axis-aligned plane); fill enclosed cavities up to a size (diploë, sinus interiors) or all
//!   of them (outer surface only); surface; drop small mesh components.
//!
//! Frames: marching cubes runs in voxel index space; vertices are mapped to world RAS+ mm by the
//! volume's affine, and triangles are flipped when that affine has a negative determinant, so
//! normals always point out of the tissue (positive signed volume).

pub mod cut;
pub mod mask;
pub mod skin;
pub mod skull;
pub mod surface;
pub mod synthetic;
mod volume;

use std::time::Instant;

use serde::Serialize;

use crate::fit::CancelFlag;
use crate::mesh::TriMesh;
pub use cut::{Cut, CutPlane, Side, SpineEnd, WorldAxis};
pub use volume::Volume;

/// Options of [`extract`]. Thresholds are in the volume's units (HU for calibrated CT).
#[derive(Clone, Debug, PartialEq)]
pub struct ExtractOptions {
    /// Skin iso-value (default −300 HU).
    pub skin_threshold: f32,
    /// Bone iso-value (default 300 HU).
    pub bone_threshold: f32,
    /// Keep only voxels whose world z (mm) lies in `[z0, z1]` (the volume of interest).
    pub crop_z: Option<(f64, f64)>,
    /// Skin: radius in mm of the probe that floods the outside air; openings narrower than
    /// about twice this (nostrils, ear canals) are closed (default 3 mm; 0 = plain flood fill).
    pub outside_probe_mm: f64,
    /// Skin: radius in mm of the opening that separates head holder and table (default 2 mm).
    pub opening_mm: f64,
    /// Skull: remove bone on one side of this world plane; `None` = automatic
    /// ([`cut::automatic_cut`], which also removes the spine column above its plane).
    pub cut: Option<CutPlane>,
    /// Skull: fill every enclosed cavity, leaving only the outer surface (default false: outer
    /// and inner table).
    pub is_outer_only: bool,
    /// Skull: enclosed cavities up to this volume (ml) are filled (diploë, sinus interiors;
    /// default 50 ml — the intracranial cavity is ~1.3 l).
    pub max_cavity_ml: f64,
    /// Skull: mesh components with fewer faces than this fraction of the largest are dropped
    /// (default 0.05).
    pub min_component_fraction: f64,
    /// Taubin smoothing iterations on both meshes (default 0 = none).
    pub smoothing_iterations: usize,
    /// Stops the extraction with [`ExtractError::Cancelled`] once set, at the next stage
    /// boundary ([`Stage`]: a stage runs to its end).
    pub cancel: Option<CancelFlag>,
}

impl Default for ExtractOptions {
    fn default() -> Self {
        Self {
            skin_threshold: -300.0,
            bone_threshold: 300.0,
            crop_z: None,
            outside_probe_mm: 3.0,
            opening_mm: 2.0,
            cut: None,
            is_outer_only: false,
            max_cavity_ml: 50.0,
            min_component_fraction: 0.05,
            smoothing_iterations: 0,
            cancel: None,
        }
    }
}

impl ExtractOptions {
    /// `Err(Cancelled)` once [`ExtractOptions::cancel`] is set.
    pub(crate) fn check_cancel(&self) -> Result<(), ExtractError> {
        match &self.cancel {
            Some(flag) if flag.is_cancelled() => Err(ExtractError::Cancelled),
            _ => Ok(()),
        }
    }
}

/// The stages reported to a progress callback, in order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Stage {
    SkinMask,
    SkinSurface,
    SkullMask,
    SkullSurface,
}

impl Stage {
    pub const ALL: [Stage; 4] = [
        Stage::SkinMask,
        Stage::SkinSurface,
        Stage::SkullMask,
        Stage::SkullSurface,
    ];
}

/// What one tissue's extraction did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TissueReport {
    pub threshold: f32,
    /// Foreground voxels after thresholding (and cropping).
    pub thresholded_voxels: usize,
    /// Voxels in the final mask.
    pub kept_voxels: usize,
    /// Voxel components discarded (not the largest).
    pub components_removed: usize,
    pub component_voxels_removed: usize,
    /// Enclosed background voxels filled in.
    pub filled_voxels: usize,
    /// Mesh components dropped after marching cubes.
    pub mesh_components_removed: usize,
    pub vertices: usize,
    pub faces: usize,
    pub seconds_mask: f64,
    pub seconds_surface: f64,
}

/// The record of an extraction (written as `report.json` by `cranio extract`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ExtractReport {
    pub dims: [usize; 3],
    /// Voxel edge lengths in mm.
    pub voxel_size_mm: [f64; 3],
    pub crop_z_mm: Option<[f64; 2]>,
    /// The skull cut used: plane (world axis, position, removed side), automatic or given, and
    /// for automatic cuts the spine end found and the column removed above the plane.
    pub cut: Cut,
    pub skin: TissueReport,
    pub skull: TissueReport,
    pub seconds_total: f64,
}

/// The result of [`extract`]: meshes in world RAS+ mm, normals out.
#[derive(Clone, Debug)]
pub struct Extraction {
    pub skin: TriMesh,
    pub skull: TriMesh,
    pub report: ExtractReport,
}

/// Why an extraction failed (bad data or options, never a bug).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ExtractError {
    #[error("no voxel at or above the {tissue} threshold {threshold}{}", crop_note(.crop_z))]
    EmptyTissue {
        tissue: &'static str,
        threshold: f32,
        crop_z: Option<(f64, f64)>,
    },
    #[error("invalid option: {0}")]
    InvalidOption(String),
    /// [`ExtractOptions::cancel`] was set.
    #[error("cancelled")]
    Cancelled,
}

fn crop_note(crop: &Option<(f64, f64)>) -> String {
    match crop {
        Some((z0, z1)) => format!(" inside the crop z ∈ [{z0}, {z1}] mm"),
        None => String::new(),
    }
}

/// Extracts skin and skull from `volume` (see the module docs).
///
/// # Errors
/// [`ExtractError::EmptyTissue`] when a threshold selects nothing, [`ExtractError::InvalidOption`]
/// for non-finite thresholds, negative radii or an empty crop.
pub fn extract(volume: &Volume, options: &ExtractOptions) -> Result<Extraction, ExtractError> {
    extract_with_progress(volume, options, &mut |_| {})
}

/// [`extract`], calling `progress` when each [`Stage`] starts.
pub fn extract_with_progress(
    volume: &Volume,
    options: &ExtractOptions,
    progress: &mut dyn FnMut(Stage),
) -> Result<Extraction, ExtractError> {
    validate(options)?;
    let start = Instant::now();
    let crop = options.crop_z.map(|(z0, z1)| (z0.min(z1), z0.max(z1)));
    options.check_cancel()?;
    progress(Stage::SkinMask);
    let (skin, skin_report) = skin::extract_skin(volume, options, crop, progress)?;
    options.check_cancel()?;
    progress(Stage::SkullMask);
    let (skull, skull_report, cut) = skull::extract_skull(volume, options, crop, progress)?;
    options.check_cancel()?;
    let size = volume.voxel_size();
    let report = ExtractReport {
        dims: volume.dims,
        voxel_size_mm: size.to_array(),
        crop_z_mm: crop.map(|(a, b)| [a, b]),
        cut,
        skin: skin_report,
        skull: skull_report,
        seconds_total: start.elapsed().as_secs_f64(),
    };
    Ok(Extraction {
        skin,
        skull,
        report,
    })
}

fn validate(options: &ExtractOptions) -> Result<(), ExtractError> {
    let invalid = |s: String| Err(ExtractError::InvalidOption(s));
    if !options.skin_threshold.is_finite() || !options.bone_threshold.is_finite() {
        return invalid("thresholds must be finite".into());
    }
    for (name, value) in [
        ("outside probe", options.outside_probe_mm),
        ("opening", options.opening_mm),
        ("max cavity", options.max_cavity_ml),
        ("min component fraction", options.min_component_fraction),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return invalid(format!("{name} must be a finite number ≥ 0, got {value}"));
        }
    }
    if let Some((z0, z1)) = options.crop_z {
        if !(z0.is_finite() && z1.is_finite()) || z0 == z1 {
            return invalid(format!("crop z range {z0}:{z1} is empty or not finite"));
        }
    }
    if options
        .cut
        .is_some_and(|plane| !plane.position_mm.is_finite())
    {
        return invalid("the cut plane's position must be finite".into());
    }
    Ok(())
}

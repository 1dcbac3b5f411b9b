//! Cephalometry on a skull and skin in template topology: landmarks placed on the template by
//! geometric rules, carried to any estimate as barycentric points, and the measurements of a
//! lateral cephalogram (the paper's first application, "radiation-free cephalometry", §1).
//!
//! Entry points:
//! - [`place_landmarks`] ([`rules`]): the landmark set of a template pair, each landmark a
//!   [`SurfacePoint`] (triangle + barycentric coordinates) on the skull or the skin found by a
//!   documented rule (an extreme point along a direction within a region of a plane section or
//!   of the vertices); a rule that finds nothing is reported in [`Placement::missing`].
//! - [`LandmarkSet::positions`]: the landmarks on any mesh pair in the template's topology (an
//!   estimate, a truth mesh), exactly the same barycentric points.
//! - [`measure`] ([`measure`](mod@measure)): midsagittal plane, SNA, SNB, ANB and the skeletal
//!   class, the mandibular plane angle, N-Me, N-ANS, ANS-Me, S-Go and ANS-Me / N-Me.
//! - [`figure::lateral_figure`]: the lateral view with landmarks, lines and a table of values.
//!
//! Frame of the rules: the template pair in mm with `+y` up, `+z` anterior and `+x` the
//! subject's left (DESIGN.md; the built-in phantom and the Bielefeld mean meshes). The
//! measurements use no frame: they are invariant to a rigid motion and a scale of the input,
//! and lengths are reported in mm given the input's mm per unit.
//!
//! Sella is inside the skull: the rules find the hypophyseal fossa on the midsagittal section's
//! cranial base and place three surface points (its floor, the dorsum sellae and tuberculum
//! sellae tips); Sella, the fossa's centre, is the fixed combination `½ floor + ¼ dorsum +
//! ¼ tuberculum` of them ([`Location::Combination`]).
//!
//! Standard deviations: a landmark's or measurement's σ is to come from the posterior samples of
//! the reconstruction (uncertainty, issue #32), which do not exist yet; until they do every σ is
//! `None` (written as `null`), never a made-up value.

pub mod figure;
mod font;
pub mod measure;
pub mod rules;
pub mod section;

pub use measure::{measure, Measurement, Measurements, SkeletalClass};
pub use rules::{place_landmarks, Placement};

use crate::mesh::TriMesh;
use glam::DVec3;

/// Which mesh of the pair a landmark lies on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Surface {
    Skull,
    Skin,
}

impl Surface {
    pub fn name(self) -> &'static str {
        match self {
            Surface::Skull => "skull",
            Surface::Skin => "skin",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "skull" => Some(Surface::Skull),
            "skin" => Some(Surface::Skin),
            _ => None,
        }
    }
}

/// A point on a mesh: `position = Σ barycentric[k] · corner k` of face `triangle`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    pub triangle: u32,
    pub barycentric: [f64; 3],
    /// The point on the mesh it was found on.
    pub position: DVec3,
}

impl SurfacePoint {
    /// The same barycentric point on `mesh` (same topology); `None` if the triangle is not in it.
    pub fn on(&self, mesh: &TriMesh) -> Option<DVec3> {
        let face = mesh.faces.get(self.triangle as usize)?;
        let mut p = DVec3::ZERO;
        for (k, &v) in face.iter().enumerate() {
            p += self.barycentric[k] * *mesh.positions.get(v as usize)?;
        }
        Some(p)
    }
}

/// Where a landmark is.
#[derive(Clone, Debug, PartialEq)]
pub enum Location {
    /// A barycentric point of the landmark's surface.
    Surface(SurfacePoint),
    /// A fixed weighted sum of other landmarks (weights sum to one), for a point that is not on
    /// a surface (Sella).
    Combination(Vec<(String, f64)>),
}

/// A named landmark of the template.
#[derive(Clone, Debug, PartialEq)]
pub struct Landmark {
    pub name: String,
    pub surface: Surface,
    pub location: Location,
}

/// The landmarks of a template pair.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LandmarkSet {
    pub landmarks: Vec<Landmark>,
}

/// A landmark's position on one mesh pair.
#[derive(Clone, Debug, PartialEq)]
pub struct Located {
    pub name: String,
    pub surface: Surface,
    pub position: DVec3,
}

/// Errors of cephalometry on user data.
#[derive(Debug, thiserror::Error)]
pub enum CephalometryError {
    #[error("landmark {name:?}: triangle {triangle} is not in the {surface} mesh ({faces} faces)")]
    TriangleOutOfRange {
        name: String,
        surface: &'static str,
        triangle: u32,
        faces: usize,
    },
    #[error("landmark {name:?} lies on the skin, but no skin mesh was given")]
    NoSkin { name: String },
    #[error(
        "landmark {name:?} combines {missing:?}, which is not in the set (or combines itself)"
    )]
    BadCombination { name: String, missing: String },
}

impl LandmarkSet {
    /// The set of a landmark file's entries on the template `skull` / `skin`: a position-only
    /// entry is snapped to the closest point of its surface (given, or the skin for the
    /// soft-tissue names of [`names::SKIN`]).
    ///
    /// # Errors
    /// A skin entry without a skin mesh.
    pub fn from_entries(
        entries: Vec<crate::io::cephalometry::LandmarkEntry>,
        skull: &TriMesh,
        skin: Option<&TriMesh>,
    ) -> Result<LandmarkSet, CephalometryError> {
        let skull_bvh = std::cell::OnceCell::new();
        let skin_bvh = std::cell::OnceCell::new();
        let mut landmarks = Vec::with_capacity(entries.len());
        for e in entries {
            let surface = e
                .surface
                .unwrap_or(if names::SKIN.contains(&e.name.as_str()) {
                    Surface::Skin
                } else {
                    Surface::Skull
                });
            let location = match (e.location, e.position) {
                (Some(location), _) => location,
                (None, position) => {
                    let position = position.unwrap_or(DVec3::NAN);
                    let bvh = match (surface, skin) {
                        (Surface::Skull, _) => {
                            skull_bvh.get_or_init(|| crate::spatial::Bvh::new(skull))
                        }
                        (Surface::Skin, Some(skin)) => {
                            skin_bvh.get_or_init(|| crate::spatial::Bvh::new(skin))
                        }
                        (Surface::Skin, None) => {
                            return Err(CephalometryError::NoSkin { name: e.name })
                        }
                    };
                    let hit = bvh.closest_point(position).ok_or_else(|| {
                        CephalometryError::TriangleOutOfRange {
                            name: e.name.clone(),
                            surface: surface.name(),
                            triangle: 0,
                            faces: 0,
                        }
                    })?;
                    Location::Surface(SurfacePoint {
                        triangle: hit.triangle,
                        barycentric: hit.barycentric,
                        position: hit.point,
                    })
                }
            };
            landmarks.push(Landmark {
                name: e.name,
                surface,
                location,
            });
        }
        Ok(LandmarkSet { landmarks })
    }

    pub fn get(&self, name: &str) -> Option<&Landmark> {
        self.landmarks.iter().find(|l| l.name == name)
    }

    /// The landmarks' positions on `skull` and `skin` (the template's topology), in the set's
    /// order. Skin landmarks are left out when `skin` is `None` and `skip_skin` holds.
    ///
    /// # Errors
    /// A triangle outside the mesh, a skin landmark without a skin (unless `skip_skin`), or a
    /// combination of a landmark that is not a surface landmark of the set.
    pub fn positions(
        &self,
        skull: &TriMesh,
        skin: Option<&TriMesh>,
        skip_skin: bool,
    ) -> Result<Vec<Located>, CephalometryError> {
        let mut out: Vec<Located> = Vec::with_capacity(self.landmarks.len());
        for l in &self.landmarks {
            let Location::Surface(point) = &l.location else {
                continue;
            };
            let mesh = match (l.surface, skin) {
                (Surface::Skull, _) => skull,
                (Surface::Skin, Some(skin)) => skin,
                (Surface::Skin, None) if skip_skin => continue,
                (Surface::Skin, None) => {
                    return Err(CephalometryError::NoSkin {
                        name: l.name.clone(),
                    })
                }
            };
            let position = point
                .on(mesh)
                .ok_or_else(|| CephalometryError::TriangleOutOfRange {
                    name: l.name.clone(),
                    surface: l.surface.name(),
                    triangle: point.triangle,
                    faces: mesh.face_count(),
                })?;
            out.push(Located {
                name: l.name.clone(),
                surface: l.surface,
                position,
            });
        }
        for l in &self.landmarks {
            let Location::Combination(parts) = &l.location else {
                continue;
            };
            let mut position = DVec3::ZERO;
            for (name, weight) in parts {
                let part = out.iter().find(|o| &o.name == name).ok_or_else(|| {
                    CephalometryError::BadCombination {
                        name: l.name.clone(),
                        missing: name.clone(),
                    }
                })?;
                position += *weight * part.position;
            }
            out.push(Located {
                name: l.name.clone(),
                surface: l.surface,
                position,
            });
        }
        // Back into the set's order.
        let order = |name: &str| self.landmarks.iter().position(|l| l.name == name);
        out.sort_by_key(|o| order(&o.name));
        Ok(out)
    }
}

/// The landmark names of the set (issue #33), skull first; bilateral ones end in ` L` (the
/// subject's left, `+x`) or ` R`.
pub mod names {
    pub const SELLA: &str = "Sella";
    pub const SELLA_FLOOR: &str = "Sella floor";
    pub const DORSUM_SELLAE: &str = "Dorsum sellae";
    pub const TUBERCULUM_SELLAE: &str = "Tuberculum sellae";
    pub const NASION: &str = "Nasion";
    pub const ORBITALE: [&str; 2] = ["Orbitale L", "Orbitale R"];
    pub const PORION: [&str; 2] = ["Porion L", "Porion R"];
    pub const ANS: &str = "ANS";
    pub const PNS: &str = "PNS";
    pub const A_POINT: &str = "A-point";
    pub const B_POINT: &str = "B-point";
    pub const POGONION: &str = "Pogonion";
    pub const GNATHION: &str = "Gnathion";
    pub const MENTON: &str = "Menton";
    pub const GONION: [&str; 2] = ["Gonion L", "Gonion R"];
    pub const CONDYLION: [&str; 2] = ["Condylion L", "Condylion R"];
    pub const ARTICULARE: [&str; 2] = ["Articulare L", "Articulare R"];
    pub const GLABELLA: &str = "Glabella";
    pub const SOFT_NASION: &str = "Soft-tissue Nasion";
    pub const PRONASALE: &str = "Pronasale";
    pub const SUBNASALE: &str = "Subnasale";
    pub const LABRALE_SUPERIUS: &str = "Labrale superius";
    pub const LABRALE_INFERIUS: &str = "Labrale inferius";
    pub const STOMION: &str = "Stomion";
    pub const SOFT_POGONION: &str = "Soft-tissue Pogonion";
    pub const SOFT_MENTON: &str = "Soft-tissue Menton";
    /// The soft-tissue landmarks (on the skin).
    pub const SKIN: [&str; 9] = [
        GLABELLA,
        SOFT_NASION,
        PRONASALE,
        SUBNASALE,
        LABRALE_SUPERIUS,
        LABRALE_INFERIUS,
        STOMION,
        SOFT_POGONION,
        SOFT_MENTON,
    ];
}

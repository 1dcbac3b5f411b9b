//! [`Similarity`]: the transform `x ↦ s·R·x + t` and its JSON form (DESIGN.md, "Units, frames").

use glam::{DAffine3, DMat3, DVec3};
use serde::{Deserialize, Serialize};

/// A similarity transform `x ↦ scale · rotation · x + translation`.
///
/// `rotation` is orthonormal (a proper rotation unless fitted with reflections allowed); `scale`
/// is positive. Named `target_from_source` where stored.
///
/// JSON (DESIGN.md): `{"scale":s,"rotation":[[r00,r01,r02],[r10,r11,r12],[r20,r21,r22]],
/// "translation":[tx,ty,tz]}` with the rotation **row-major** (`rotation[i][j]` = row i, column j;
/// glam's matrices are column-major, so the conversion transposes). Reading checks that the scale is
/// positive and finite and the rotation orthonormal to 1e-6.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SimilarityJson", into = "SimilarityJson")]
pub struct Similarity {
    pub scale: f64,
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Default for Similarity {
    fn default() -> Self {
        Self::identity()
    }
}

impl Similarity {
    pub fn identity() -> Self {
        Self {
            scale: 1.0,
            rotation: DMat3::IDENTITY,
            translation: DVec3::ZERO,
        }
    }

    /// `scale · rotation · p + translation`.
    #[inline]
    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.scale * (self.rotation * p) + self.translation
    }

    /// `scale · rotation · v` (a direction or difference vector: no translation).
    #[inline]
    pub fn apply_vector(&self, v: DVec3) -> DVec3 {
        self.scale * (self.rotation * v)
    }

    /// The inverse `y ↦ (1/s)·Rᵀ·(y − t)` (for an orthonormal rotation; scale must be non-zero).
    pub fn inverse(&self) -> Self {
        let inverse_scale = 1.0 / self.scale;
        let rotation = self.rotation.transpose();
        Self {
            scale: inverse_scale,
            rotation,
            translation: -inverse_scale * (rotation * self.translation),
        }
    }

    /// `self ∘ other`: first `other`, then `self` (`a_from_c = a_from_b.compose(&b_from_c)`).
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            scale: self.scale * other.scale,
            rotation: self.rotation * other.rotation,
            translation: self.apply_vector(other.translation) + self.translation,
        }
    }

    /// The rigid part (rotation and translation, scale 1), as used to bring registered meshes into
    /// the template frame before PCA.
    pub fn rigid_part(&self) -> Self {
        Self {
            scale: 1.0,
            ..*self
        }
    }

    /// The same map as a glam affine transform (linear part `s·R`).
    pub fn to_affine(&self) -> DAffine3 {
        DAffine3 {
            matrix3: self.rotation * self.scale,
            translation: self.translation,
        }
    }
}

/// The JSON layout of [`Similarity`] (row-major rotation).
#[derive(Serialize, Deserialize)]
struct SimilarityJson {
    scale: f64,
    rotation: [[f64; 3]; 3],
    translation: [f64; 3],
}

impl From<Similarity> for SimilarityJson {
    fn from(s: Similarity) -> Self {
        let r = s.rotation;
        Self {
            scale: s.scale,
            rotation: [
                r.row(0).to_array(),
                r.row(1).to_array(),
                r.row(2).to_array(),
            ],
            translation: s.translation.to_array(),
        }
    }
}

impl TryFrom<SimilarityJson> for Similarity {
    type Error = String;

    fn try_from(json: SimilarityJson) -> Result<Self, String> {
        if !(json.scale.is_finite() && json.scale > 0.0) {
            return Err(format!("scale {} is not positive and finite", json.scale));
        }
        // `from_cols_array_2d` reads columns; the JSON holds rows.
        let rotation = DMat3::from_cols_array_2d(&json.rotation).transpose();
        let error = (rotation.transpose() * rotation - DMat3::IDENTITY)
            .to_cols_array()
            .iter()
            .fold(0.0f64, |m, e| m.max(e.abs()));
        if !error.is_finite() || error > 1e-6 {
            return Err(format!(
                "rotation is not orthonormal (|RᵀR − I| = {error:e})"
            ));
        }
        let translation = DVec3::from_array(json.translation);
        if !translation.is_finite() {
            return Err("translation is not finite".into());
        }
        Ok(Self {
            scale: json.scale,
            rotation,
            translation,
        })
    }
}

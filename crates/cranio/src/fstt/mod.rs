//! FSTT radii (§4.2).

//! Registration on the real meshes in `../shared/data` (skipped with a printed reason when
//! absent).

use cranio::registration::{self, RegisterOptions};
use cranio_testkit::shared_data;

/// The Bielefeld mean skin aligned automatically to the Lee Perry-Smith head scan, a bust (head,
/// neck and shoulders, arbitrary units) whose centroid and radius are the chest's: the part
/// hypotheses of `registration::align` put the template on the head. Similarity only; the
/// template → scan RMS (template-frame mm) was 9.97 mm before them (a wrong orientation) and is
/// 3.3 mm from a hand-made near-identity start.
#[test]
fn mean_skin_aligns_automatically_to_a_head_and_shoulders_scan() {
    let (Some(template), Some(scan)) = (
        shared_data("bielefeld-mean/skin.off"),
        shared_data("lee-perry-smith/LeePerrySmith.obj"),
    ) else {
        return;
    };
    let template = cranio::io::read_mesh(&template).unwrap();
    let scan = cranio::io::read_mesh(&scan).unwrap();
    let options = RegisterOptions {
        nonrigid: None,
        ..RegisterOptions::default()
    };
    let r = registration::register(&template, &scan, None, None, &options, &mut |_| {}).unwrap();
    let d = r.distances;
    eprintln!(
        "mean skin → Lee Perry-Smith, similarity: template → scan RMS {:.2} mm, scan → template \
         {:.2} mm (the shoulders), scale {:.4}",
        d.registered_to_target_rms, d.target_to_registered_rms, r.target_from_template.scale
    );
    assert!(
        d.registered_to_target_rms < 5.0,
        "template → scan RMS {} mm",
        d.registered_to_target_rms
    );
    // Upright: the template's up axis (+y) stays up in the scan (+y).
    let up = r.target_from_template.rotation * cranio::DVec3::Y;
    assert!(up.y > 0.9, "template up maps to {up}");
}

//! The Rust side of `bench/python_instance.sh`: the median time of the call that
//! `cranio.Model.instance` makes (σ → weights, then Eq. 5), on the model of
//! `cranio::fit::synthetic::random_core_model` for the given meshes, ranks and seed (the Python
//! side builds the same model with `cranio.testing.random_core_model`).
//!
//! `cargo run --release -p cranio --example instance_timing -- SKIN SKULL R_SKULL R_FSTT RUNS`

use cranio::fit::synthetic::random_core_model;
use std::path::Path;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [skin, skull, r_skull, r_fstt, runs] = &args[..] else {
        return Err("usage: instance_timing SKIN SKULL R_SKULL R_FSTT RUNS".into());
    };
    let skin = cranio::io::read_mesh(Path::new(skin))?;
    let skull = cranio::io::read_mesh(Path::new(skull))?;
    let (r_skull, r_fstt, runs): (usize, usize, usize) =
        (r_skull.parse()?, r_fstt.parse()?, runs.parse()?);
    let model = random_core_model(&skin, &skull, r_skull, r_fstt, 0, 1.0, 1);
    let ml = &model.multilinear;
    let (c_skull, c_fstt) = ([1.0, -0.5], [0.75]);
    let call = || {
        let w_skull = ml.weights_skull(&c_skull).expect("2 coordinates fit");
        let w_fstt = ml.weights_fstt(&c_fstt).expect("1 coordinate fits");
        ml.evaluate(&w_skull, &w_fstt)
    };
    std::hint::black_box(call());
    let mut seconds: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(call());
            start.elapsed().as_secs_f64()
        })
        .collect();
    seconds.sort_by(f64::total_cmp);
    println!(
        "{{\"rust_median_s\": {}, \"runs\": {runs}, \"d_vert\": {}, \"r_skull\": {r_skull}, \
         \"r_fstt\": {r_fstt}, \"threads\": {}}}",
        seconds[seconds.len() / 2],
        ml.d_vert(),
        rayon::current_num_threads()
    );
    Ok(())
}

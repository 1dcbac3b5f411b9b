//! Landmark files at scale: parsing a million-landmark cranio JSON file (with the repeated-name
//! check) and matching two such sets by name. Baseline in the same run: the linear search per
//! name that matching used before, on fewer landmarks (it is quadratic).
//!
//! `cargo bench -p cranio --bench landmarks`

use cranio::io::landmarks::{match_landmarks, parse_landmarks, Landmark, LandmarkFormat};
use cranio_testkit::median_seconds;

const RUNS: usize = 5;

/// cranio JSON text of `n` landmarks `p0 … p{n-1}`.
fn json(n: usize) -> String {
    let entries: Vec<String> = (0..n)
        .map(|i| {
            format!(
                "{{\"name\":\"p{i}\",\"position\":[{i}.25,-1.5,{}]}}",
                i % 97
            )
        })
        .collect();
    format!("{{\"landmarks\":[{}]}}", entries.join(","))
}

/// The matching before: a linear search of `b` per landmark of `a`.
fn linear_search_match(a: &[Landmark], b: &[Landmark]) -> usize {
    a.iter()
        .filter(|la| b.iter().any(|lb| lb.name == la.name))
        .count()
}

fn main() {
    let n = 1_000_000;
    let text = json(n);
    let parse = median_seconds(RUNS, || {
        parse_landmarks(text.as_bytes(), LandmarkFormat::Json, "bench.json").unwrap()
    });
    let a = parse_landmarks(text.as_bytes(), LandmarkFormat::Json, "bench.json").unwrap();
    let mut b = a.clone();
    b.reverse();
    let matched = median_seconds(RUNS, || match_landmarks(&a, &b));
    println!(
        "{n} landmarks ({} MB of JSON): parse {parse}, match by name {matched}",
        text.len() >> 20
    );
    let small = 20_000;
    let (a, b) = (&a[..small], &b[n - small..]);
    let linear = median_seconds(3, || linear_search_match(a, b));
    let hashed = median_seconds(3, || match_landmarks(a, b));
    println!("{small} landmarks: linear search per name {linear}, match by name {hashed}");
}

//! `cranio` — the command-line tool. Commands are added with the pipeline stages.
fn main() {
    println!("cranio {}", env!("CARGO_PKG_VERSION"));
}

fn main() {
    println!("focalpose {}", env!("CARGO_PKG_VERSION"));
}

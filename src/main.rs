//! The `focalpose` command line; everything is in the library (`focalpose::cli`).

fn main() {
    std::process::exit(focalpose::cli::main());
}

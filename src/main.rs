fn main() {
    std::process::exit(focalpose::cli::main());
}

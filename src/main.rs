fn main() {
    std::process::exit(reachflow::cli::main());
}

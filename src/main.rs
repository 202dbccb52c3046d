//! The `saltecs` command line (see `saltecs::App`, which a user's own crate
//! runs with its probes added).

fn main() -> std::process::ExitCode {
    saltecs::App::new().run()
}

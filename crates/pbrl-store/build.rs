//! Compiles `schemas/pbrl/v1/*.proto` without a system `protoc`: protox parses the
//! schema into a FileDescriptorSet, which is both embedded (it is the MCAP schema
//! record's data) and handed to prost-build for the Rust message types.
use prost::Message;
use std::path::PathBuf;

fn main() {
    // The manifest directory of this build, read when the script runs: `env!` would bake in
    // the checkout the script was compiled in, and a target directory shared by two checkouts
    // then compiles one's schema into the other.
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR")).join("../../schemas");
    let proto = root.join("pbrl/v1/trajectory.proto");
    println!("cargo:rerun-if-changed={}", proto.display());
    let fds = protox::Compiler::new([&root])
        .expect("schemas directory")
        .include_source_info(false)
        .include_imports(true)
        .open_files(["pbrl/v1/trajectory.proto"])
        .unwrap_or_else(|e| panic!("cannot compile {}: {e}", proto.display()))
        .file_descriptor_set();
    let out = PathBuf::from(std::env::var("OUT_DIR").unwrap());
    std::fs::write(out.join("trajectory_fds.bin"), fds.encode_to_vec()).unwrap();
    prost_build::Config::new()
        .compile_fds(fds)
        .expect("prost-build code generation");
}

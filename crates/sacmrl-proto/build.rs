//! Compiles `proto/sacmrl/v1/sacmrl.proto` with protox (a pure-Rust protobuf compiler, so no
//! system `protoc` is needed) and generates the prost messages and tonic clients and servers
//! from the resulting descriptor set. The encoded descriptor set is written to
//! `$OUT_DIR/sacmrl_v1_descriptor.bin` for gRPC reflection.

use std::path::PathBuf;

use prost::Message;

const PROTO_ROOT: &str = "../../proto";
const PROTO_FILE: &str = "sacmrl/v1/sacmrl.proto";

fn main() {
    let proto_path = PathBuf::from(PROTO_ROOT).join(PROTO_FILE);
    println!("cargo:rerun-if-changed={}", proto_path.display());
    println!("cargo:rerun-if-changed=build.rs");

    let fds = match protox::compile([PROTO_FILE], [PROTO_ROOT]) {
        Ok(fds) => fds,
        Err(e) => panic!("compiling {}: {e:?}", proto_path.display()),
    };
    let out_dir = PathBuf::from(std::env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let descriptor_path = out_dir.join("sacmrl_v1_descriptor.bin");
    std::fs::write(&descriptor_path, fds.encode_to_vec())
        .unwrap_or_else(|e| panic!("writing {}: {e}", descriptor_path.display()));

    tonic_prost_build::configure()
        .build_client(true)
        .build_server(true)
        .emit_rerun_if_changed(false)
        // Bad request bytes are INVALID_ARGUMENT, not INTERNAL (src/codec.rs).
        .codec_path("crate::codec::SacmrlCodec")
        // `sacmrl status --json` prints the status message itself (field names as in the proto).
        .type_attribute(".sacmrl.v1.TrainingStatus", "#[derive(serde::Serialize)]")
        .type_attribute(".sacmrl.v1.WorkerInfo", "#[derive(serde::Serialize)]")
        .type_attribute(".sacmrl.v1.RejectCount", "#[derive(serde::Serialize)]")
        .compile_fds(fds)
        .unwrap_or_else(|e| panic!("generating code for {}: {e}", proto_path.display()));
}

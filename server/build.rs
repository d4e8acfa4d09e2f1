//! Compiles `proto/driveline/v1/driveline.proto` with protox (no protoc binary needed) into the
//! tonic/prost code and the encoded file descriptor set served by reflection.

fn main() {
    #[cfg(feature = "grpc")]
    grpc();
}

#[cfg(feature = "grpc")]
fn grpc() {
    use prost::Message;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../proto");
    let file = root.join("driveline/v1/driveline.proto");
    println!("cargo:rerun-if-changed={}", file.display());
    let fds = protox::compile([&file], [&root]).expect("compile driveline.proto");
    let out = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"));
    std::fs::write(out.join("driveline_descriptor.bin"), fds.encode_to_vec()).expect("write descriptor set");
    // Raw tensor bytes as `Bytes`: decoding slices the received buffer instead of copying it,
    // and encoding reads the values' own memory.
    tonic_prost_build::configure()
        .bytes(".driveline.v1.Tensor.raw")
        .bytes(".driveline.v1.DoubleTensor.raw")
        .bytes(".driveline.v1.StepResponse.rewards_raw")
        .bytes(".driveline.v1.StepResponse.flags_raw")
        .compile_fds(fds)
        .expect("generate gRPC code");
}

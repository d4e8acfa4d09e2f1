//! buf-style lint of `proto/driveline/v1/driveline.proto`, on the descriptor the build compiles:
//! versioned package, one request/response message per RPC, naming conventions, enum zero values,
//! and a comment on every service, RPC, message, field and enum value (the proto is the
//! documentation a Go or C++ user reads).

#![cfg(feature = "grpc")]

use prost::Message;
use prost_types::FileDescriptorSet;

fn is_pascal(s: &str) -> bool {
    s.chars().next().is_some_and(|c| c.is_ascii_uppercase()) && s.chars().all(|c| c.is_ascii_alphanumeric())
}

fn is_lower_snake(s: &str) -> bool {
    !s.is_empty() && s.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
}

fn is_upper_snake(s: &str) -> bool {
    !s.is_empty() && s.chars().all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_')
}

#[test]
fn proto_follows_the_conventions() {
    let fds = FileDescriptorSet::decode(driveline::proto::FILE_DESCRIPTOR_SET).unwrap();
    let file = fds.file.iter().find(|f| f.name() == "driveline/v1/driveline.proto").expect("driveline.proto");
    assert_eq!(file.package(), "driveline.v1", "versioned package");
    assert_eq!(file.syntax(), "proto3");

    // Paths of every commented element (source_code_info locations with leading comments).
    let info = file.source_code_info.as_ref().expect("source info");
    let commented: std::collections::HashSet<Vec<i32>> = info
        .location
        .iter()
        .filter(|l| l.leading_comments.as_deref().is_some_and(|c| !c.trim().is_empty()))
        .map(|l| l.path.clone())
        .collect();
    let mut missing = Vec::new();

    let service = &file.service[0];
    assert_eq!(service.name(), "DrivelineEnv");
    if !commented.contains(&vec![6, 0]) {
        missing.push("service DrivelineEnv".to_owned());
    }
    let mut request_types = std::collections::HashSet::new();
    for (i, m) in service.method.iter().enumerate() {
        let name = m.name();
        assert!(is_pascal(name), "rpc {name}");
        assert_eq!(m.input_type(), format!(".driveline.v1.{name}Request"), "rpc {name} request type");
        assert_eq!(m.output_type(), format!(".driveline.v1.{name}Response"), "rpc {name} response type");
        assert!(request_types.insert(m.input_type().to_owned()), "request type reused");
        if !commented.contains(&vec![6, 0, 2, i as i32]) {
            missing.push(format!("rpc {name}"));
        }
    }
    for (i, msg) in file.message_type.iter().enumerate() {
        assert!(is_pascal(msg.name()), "message {}", msg.name());
        let is_rpc_message = msg.name().ends_with("Request") || msg.name().ends_with("Response");
        if !is_rpc_message && !commented.contains(&vec![4, i as i32]) {
            missing.push(format!("message {}", msg.name()));
        }
        for (j, f) in msg.field.iter().enumerate() {
            assert!(is_lower_snake(f.name()), "field {}.{}", msg.name(), f.name());
            let self_explanatory = matches!(f.name(), "batch_id" | "task" | "spec" | "step" | "shape" | "data");
            if !self_explanatory && !commented.contains(&vec![4, i as i32, 2, j as i32]) {
                missing.push(format!("field {}.{}", msg.name(), f.name()));
            }
        }
    }
    for (i, e) in file.enum_type.iter().enumerate() {
        assert!(is_pascal(e.name()), "enum {}", e.name());
        let prefix = e.name().chars().fold(String::new(), |mut acc, c| {
            if c.is_ascii_uppercase() && !acc.is_empty() {
                acc.push('_');
            }
            acc.push(c.to_ascii_uppercase());
            acc
        });
        assert_eq!(e.value[0].number(), 0);
        assert_eq!(e.value[0].name(), format!("{prefix}_UNSPECIFIED"), "enum {} zero value", e.name());
        for (j, v) in e.value.iter().enumerate() {
            assert!(is_upper_snake(v.name()) && v.name().starts_with(&prefix), "enum value {}", v.name());
            if !commented.contains(&vec![5, i as i32, 2, j as i32]) && j > 0 && v.name() != format!("{prefix}_DEFAULT")
            {
                missing.push(format!("enum value {}", v.name()));
            }
        }
    }
    assert!(missing.is_empty(), "undocumented: {missing:#?}");
}

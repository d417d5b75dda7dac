//! Wire-level helpers: endpoint URIs and the gRPC reflection service. (Clocks, default
//! addresses and reconnect backoff are runtime matters: `sacmrl_runtime::net`.)

use tonic_reflection::server::v1::{ServerReflection, ServerReflectionServer};

use crate::FILE_DESCRIPTOR_SET;

/// A URI for `tonic::transport::Endpoint`: `host:port` becomes `http://host:port`; an address
/// that already has a scheme (`http://…`, `https://…`) is returned as it is.
pub fn endpoint_uri(addr: &str) -> String {
    if addr.contains("://") {
        addr.to_string()
    } else {
        format!("http://{addr}")
    }
}

/// The gRPC reflection service (v1) describing the sacmrl.v1 services and the reflection
/// service itself, built from [`FILE_DESCRIPTOR_SET`].
pub fn reflection_service() -> ServerReflectionServer<impl ServerReflection> {
    tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
        .build_v1()
        .expect("the embedded sacmrl.v1 descriptor set is valid")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoint_uris() {
        assert_eq!(endpoint_uri("127.0.0.1:50051"), "http://127.0.0.1:50051");
        assert_eq!(endpoint_uri("learner:50052"), "http://learner:50052");
        assert_eq!(endpoint_uri("http://h:1"), "http://h:1");
        assert_eq!(endpoint_uri("https://h:1"), "https://h:1");
    }

    #[test]
    fn reflection_service_builds() {
        let _service = reflection_service();
    }
}

//! Errors of the wire layer.

/// Everything that can fail when opening services or moving samples.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    /// The pipeline prefix or root path is not a valid iceoryx2 file name / path.
    #[error("invalid transport setting {field} = {value:?}: {reason}")]
    InvalidSetting {
        /// Config key.
        field: &'static str,
        /// The value found.
        value: String,
        /// What is expected.
        reason: &'static str,
    },
    /// An iceoryx2 node, service or port could not be created or opened.
    #[error("cannot {operation} for service {service:?}: {detail}")]
    Ipc {
        /// What was attempted, e.g. "open the pub-sub service".
        operation: &'static str,
        /// The service name.
        service: String,
        /// iceoryx2's error.
        detail: String,
    },
    /// A shared-memory file of the pipeline's prefix belongs to another user, or cannot be made
    /// owner-only: someone else holds (or planted) the namespace.
    #[error("{path}: {reason}; pick another `transport.prefix`")]
    Namespace {
        /// The file under /dev/shm.
        path: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A loan asked for more elements than the publisher was sized for.
    #[error(
        "service {service:?}: sample of {requested} elements exceeds the configured max-len {max_len}"
    )]
    TooLarge {
        /// The service name.
        service: String,
        /// Elements asked for.
        requested: usize,
        /// Elements the publisher was created for.
        max_len: usize,
    },
}

impl WireError {
    pub(crate) fn ipc(operation: &'static str, service: &str, err: impl core::fmt::Debug) -> Self {
        Self::Ipc {
            operation,
            service: service.to_owned(),
            detail: format!("{err:?}"),
        }
    }
}

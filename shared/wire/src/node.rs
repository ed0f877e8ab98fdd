//! One pipeline's iceoryx2 namespace: config from the `[transport]` section, nodes, cleanup.

use iceoryx2::config::Config;
use iceoryx2::prelude::*;

use crate::error::WireError;
use crate::qos::TransportConfig;

/// The iceoryx2 service flavour every process of the pipeline uses (inter-process, not `Send`).
pub type IpcNode = Node<ipc::Service>;

/// The iceoryx2 config for one pipeline: default settings with the pipeline's own prefix and,
/// when given, root path.
pub fn iceoryx_config(transport: &TransportConfig) -> Result<Config, WireError> {
    let mut config = Config::default();
    config.global.prefix =
        FileName::new(transport.prefix.as_bytes()).map_err(|_| WireError::InvalidSetting {
            field: "transport.prefix",
            value: transport.prefix.clone(),
            reason: "expected a short file name (letters, digits, '_', '-', '.'; no '/')",
        })?;
    if let Some(root) = &transport.root_path {
        let mut path = root.clone();
        if !path.ends_with('/') {
            path.push('/');
        }
        let path = Path::new(path.as_bytes()).map_err(|_| WireError::InvalidSetting {
            field: "transport.root-path",
            value: root.clone(),
            reason: "expected an absolute directory path",
        })?;
        config.global.set_root_path(&path);
    }
    Ok(config)
}

/// Creates this process's node, named e.g. `flowssc-coarse`, in the pipeline's namespace.
/// Creating a node also removes the resources of dead nodes left by crashed processes.
pub fn create_node(transport: &TransportConfig, name: &str) -> Result<IpcNode, WireError> {
    let config = iceoryx_config(transport)?;
    let node_name = NodeName::new(name).map_err(|_| WireError::InvalidSetting {
        field: "node name",
        value: name.to_owned(),
        reason: "expected a short node name",
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| WireError::ipc("create the node", name, e))
}

/// A node of the pipeline as [`list_nodes`] sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// Node name (`flowssc-<stage>`), empty when unreadable.
    pub name: String,
    /// Owning process.
    pub pid: i32,
    /// Whether the owning process still holds the node's liveness lock.
    pub alive: bool,
}

/// Lists the pipeline's nodes (alive and dead) with their names and process ids.
pub fn list_nodes(transport: &TransportConfig) -> Result<Vec<NodeInfo>, WireError> {
    use iceoryx2::node::NodeView;
    let config = iceoryx_config(transport)?;
    let mut nodes = Vec::new();
    let info = |view: &dyn NodeView, alive| {
        view.details().as_ref().map(|d| NodeInfo {
            name: d.name().as_str().to_owned(),
            pid: d.process_id().value(),
            alive,
        })
    };
    Node::<ipc::Service>::list(&config, |state| {
        let entry = match &state {
            NodeState::Alive(view) => info(view, true),
            NodeState::Dead(view) => info(view, false),
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => None,
        };
        nodes.extend(entry);
        CallbackProgression::Continue
    })
    .map_err(|e| WireError::ipc("list the nodes", &transport.prefix, e))?;
    Ok(nodes)
}

/// Removes the stale resources of every dead node of the pipeline; returns (cleaned, failed).
pub fn cleanup_dead_nodes(node: &IpcNode) -> (u64, u64) {
    let state = node.try_cleanup_dead_nodes();
    (state.cleanups, state.failed_cleanups)
}

/// Removes the pipeline's persistent per-prefix segment (iceoryx2 keeps a small node-counter
/// file per prefix, `<prefix>…node.<version>.global_mgmt`, that no node owns). Only the owner of
/// the prefix (the supervisor, after reaping its children, or a test) calls this; it does
/// nothing and returns `false` while any node of the prefix, alive or dead, still exists.
pub fn release_namespace(transport: &TransportConfig) -> Result<bool, WireError> {
    if !list_nodes(transport)?.is_empty() {
        return Ok(false);
    }
    let config = iceoryx_config(transport)?;
    // SAFETY: iceoryx2 requires that no process uses the prefix while its management segment is
    // removed. The list above found no node of the prefix, and by contract only the prefix's
    // owner calls this once its own nodes are dropped and its children reaped.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) }
        .map_err(|e| WireError::ipc("remove the management segment", &transport.prefix, e))
}

/// The files in /dev/shm whose names start with `prefix` (a pipeline's iceoryx2 prefix): what
/// a run leaves behind. Empty where /dev/shm is unreadable.
pub fn shm_files(prefix: &str) -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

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
    precreate_node_counter(&transport.prefix, std::path::Path::new(SHM_DIR))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(&config)
        .create::<ipc::Service>()
        .map_err(|e| WireError::ipc("create the node", name, e))?;
    close_namespace(&transport.prefix, std::path::Path::new(SHM_DIR))?;
    Ok(node)
}

/// The iceoryx2 release (major, minor, patch) whose node-counter file this module reproduces;
/// Cargo.toml pins iceoryx2 to it, and a test checks the file against iceoryx2's own.
const ICEORYX2_VERSION: (u64, u64, u64) = (0, 10, 0);

/// The SHA-1 of the node-counter segment's type name, which starts its file name.
const NODE_COUNTER_TYPE_HASH: &str = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";

/// What follows the prefix in the name of iceoryx2's node-counter file: the type hash,
/// `_node`, the package version and the config's `global_mgmt_suffix`.
fn node_counter_tail() -> String {
    let (major, minor, patch) = ICEORYX2_VERSION;
    format!("{NODE_COUNTER_TYPE_HASH}_node.{major}_{minor}_{patch}.global_mgmt")
}

/// The initialised content of a node-counter segment as iceoryx2 lays it out (`Data<State>`:
/// the package version as `major << 32 | minor << 16 | patch`, then the `AtomicU32` node
/// counter at 0, padded to 16 bytes).
fn node_counter_bytes() -> [u8; 16] {
    let (major, minor, patch) = ICEORYX2_VERSION;
    let version: u64 = (major << 32) | (minor << 16) | patch;
    let mut bytes = [0u8; 16];
    bytes[..8].copy_from_slice(&version.to_ne_bytes());
    bytes
}

/// Creates the prefix's node-counter file owner-only before iceoryx2 would create it
/// world-writable (see [`close_namespace`]), so it is never open to other users, not even for
/// the moment between iceoryx2's creation and the `chmod`. The file is made as iceoryx2 makes
/// its own: created exclusively, writable only (so an opener waits), the initialised segment
/// written, then made readable (0600), which tells openers it is ready. An existing file is
/// left to [`close_namespace`]'s checks.
pub(crate) fn precreate_node_counter(
    prefix: &str,
    shm_dir: &std::path::Path,
) -> Result<(), WireError> {
    use std::io::Write;
    use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
    let path = shm_dir.join(format!("{prefix}{}", node_counter_tail()));
    let fail = |e: std::io::Error| WireError::Namespace {
        path: path.display().to_string(),
        reason: format!("cannot create the node counter owner-only: {e}"),
    };
    let mut file = match std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o200)
        .open(&path)
    {
        Ok(file) => file,
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => return Ok(()),
        // No shared-memory folder to prepare (iceoryx2 reports its own error).
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(()),
        Err(e) => return Err(fail(e)),
    };
    file.write_all(&node_counter_bytes()).map_err(fail)?;
    file.set_permissions(std::fs::Permissions::from_mode(0o600))
        .map_err(fail)
}

/// Where POSIX shared memory (iceoryx2's segments) lives on Linux.
const SHM_DIR: &str = "/dev/shm";

/// Makes the prefix's node-counter file owner-only. iceoryx2 0.10 creates it world-writable
/// (0666: `enable_global_access` in `GlobalManagementSegment`, so that several users can share a
/// domain); every other file of a node or service is already 0600. Called after each node is
/// created (the file exists from then on): a counter file of another user means someone else
/// holds, or planted, the namespace, and the node is refused. The window between iceoryx2's
/// creation and this call was open; [`precreate_node_counter`] now closes it by creating the
/// file first (this check stays for a file made by another process or user).
pub(crate) fn close_namespace(prefix: &str, shm_dir: &std::path::Path) -> Result<(), WireError> {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let Ok(entries) = std::fs::read_dir(shm_dir) else {
        return Ok(());
    };
    let me = std::fs::metadata("/proc/self").map(|m| m.uid()).ok();
    for entry in entries.filter_map(Result::ok) {
        let name = entry.file_name().to_string_lossy().into_owned();
        if !is_node_counter(prefix, &name) {
            continue;
        }
        let path = entry.path();
        let fail = |reason: String| WireError::Namespace {
            path: path.display().to_string(),
            reason,
        };
        let meta = std::fs::symlink_metadata(&path).map_err(|e| fail(e.to_string()))?;
        if !meta.file_type().is_file() {
            return Err(fail("not a regular file".into()));
        }
        if me.is_some_and(|uid| uid != meta.uid()) {
            return Err(fail(format!("owned by uid {}, not this user", meta.uid())));
        }
        if meta.mode() & 0o077 != 0 {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o600))
                .map_err(|e| fail(format!("cannot make it owner-only: {e}")))?;
        }
    }
    Ok(())
}

/// Whether `name` is the node-counter file of exactly `prefix`: `<prefix><40 hex>_node.<version>
/// .global_mgmt` (a longer prefix that starts with ours is another namespace).
fn is_node_counter(prefix: &str, name: &str) -> bool {
    let Some(rest) = name.strip_prefix(prefix) else {
        return false;
    };
    let (hash, tail) = rest.split_at(rest.len().min(40));
    hash.len() == 40
        && hash.bytes().all(|b| b.is_ascii_hexdigit())
        && tail.starts_with("_node.")
        && tail.ends_with(".global_mgmt")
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

#[cfg(test)]
mod tests {
    use std::os::unix::fs::PermissionsExt;

    use super::*;

    const HASH: &str = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";

    fn scratch(tag: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("flowssc-wire-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir(&dir).unwrap();
        dir
    }

    fn mode(path: &std::path::Path) -> u32 {
        std::fs::metadata(path).unwrap().permissions().mode() & 0o777
    }

    #[test]
    fn names_the_counter_of_exactly_this_prefix() {
        let counter = format!("p_{HASH}_node.0_10_0.global_mgmt");
        assert!(is_node_counter("p_", &counter));
        assert!(!is_node_counter("p_x", &counter));
        assert!(
            !is_node_counter("p", &counter),
            "prefix p_ is another namespace than p"
        );
        assert!(!is_node_counter("p_", &format!("p_{HASH}_1234.data")));
        assert!(!is_node_counter("p_", "p_short_node.0_10_0.global_mgmt"));
    }

    #[test]
    fn makes_the_world_writable_counter_owner_only_and_leaves_the_rest() {
        let dir = scratch("close");
        let counter = dir.join(format!("p_{HASH}_node.0_10_0.global_mgmt"));
        let other = dir.join(format!("q_{HASH}_node.0_10_0.global_mgmt"));
        for f in [&counter, &other] {
            std::fs::write(f, b"x").unwrap();
            std::fs::set_permissions(f, std::fs::Permissions::from_mode(0o666)).unwrap();
        }
        close_namespace("p_", &dir).unwrap();
        assert_eq!(mode(&counter), 0o600);
        assert_eq!(
            mode(&other),
            0o666,
            "another prefix's file is not ours to change"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn refuses_a_counter_that_is_not_a_plain_file() {
        let dir = scratch("link");
        let counter = dir.join(format!("p_{HASH}_node.0_10_0.global_mgmt"));
        std::os::unix::fs::symlink("/etc/passwd", &counter).unwrap();
        let err = close_namespace("p_", &dir).unwrap_err().to_string();
        assert!(
            err.contains("not a regular file") && err.contains("transport.prefix"),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    /// The counter file iceoryx2 0.10 creates on its own has the name and content that
    /// `precreate_node_counter` writes, and iceoryx2 counts nodes in a file made by it.
    #[test]
    fn the_precreated_counter_is_the_one_iceoryx2_uses() {
        let prefix = format!("wireown{}_", std::process::id());
        let transport = TransportConfig {
            prefix: prefix.clone(),
            ..TransportConfig::default()
        };
        let name = format!("{SHM_DIR}/{prefix}{}", node_counter_tail());
        // iceoryx2 alone: its file has our name, our version word and counts one node.
        let node = NodeBuilder::new()
            .config(&iceoryx_config(&transport).unwrap())
            .create::<ipc::Service>()
            .unwrap();
        let theirs = std::fs::read(&name).expect("iceoryx2 made the counter file we name");
        assert_eq!(theirs.len(), 16);
        assert_eq!(
            theirs[..8],
            node_counter_bytes()[..8],
            "package version word"
        );
        assert_eq!(u32::from_ne_bytes(theirs[8..12].try_into().unwrap()), 1);
        drop(node);
        release_namespace(&transport).unwrap();
        assert!(!std::path::Path::new(&name).exists());

        // Ours first: owner-only at once, and iceoryx2 counts its nodes in it.
        precreate_node_counter(&prefix, std::path::Path::new(SHM_DIR)).unwrap();
        assert_eq!(mode(std::path::Path::new(&name)), 0o600);
        let a = create_node(&transport, "own-a").unwrap();
        let b = create_node(&transport, "own-b").unwrap();
        let ours = std::fs::read(&name).unwrap();
        assert_eq!(u32::from_ne_bytes(ours[8..12].try_into().unwrap()), 2);
        assert_ne!(a.id(), b.id());
        assert_eq!(mode(std::path::Path::new(&name)), 0o600);
        // An existing file is left alone.
        precreate_node_counter(&prefix, std::path::Path::new(SHM_DIR)).unwrap();
        drop((a, b));
        release_namespace(&transport).unwrap();
    }

    #[test]
    fn a_created_node_leaves_no_world_accessible_file() {
        let transport = TransportConfig {
            prefix: format!("wiremode{}_", std::process::id()),
            ..TransportConfig::default()
        };
        let node = create_node(&transport, "mode-test").unwrap();
        let files = crate::shm_files(&transport.prefix);
        assert!(!files.is_empty());
        for f in &files {
            let m = mode(&std::path::Path::new(SHM_DIR).join(f));
            assert_eq!(m & 0o077, 0, "{f} is {m:o}");
        }
        drop(node);
        release_namespace(&transport).unwrap();
    }
}

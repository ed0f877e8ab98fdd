//! What `flowssc top` reads beside the heartbeats: the pipeline's nodes (which processes hold
//! the prefix, alive or dead), its shared-memory files, and a process's current resident set.

use flowssc_wire::{NodeInfo, TransportConfig, list_nodes};

/// The pipeline's shared memory: files in /dev/shm of the prefix and their total size.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ShmUse {
    /// Files (iceoryx2 segments, node and service records).
    pub files: usize,
    /// Their sizes added up, bytes (what the segments reserve; touched pages are fewer).
    pub bytes: u64,
}

/// The shared-memory files of `prefix` in /dev/shm (nothing where it is unreadable).
pub fn shm_use(prefix: &str) -> ShmUse {
    let Ok(dir) = std::fs::read_dir("/dev/shm") else {
        return ShmUse::default();
    };
    let mut usage = ShmUse::default();
    for entry in dir.filter_map(Result::ok) {
        if !entry.file_name().to_string_lossy().starts_with(prefix) {
            continue;
        }
        if let Ok(meta) = entry.metadata() {
            usage.files += 1;
            usage.bytes += meta.len();
        }
    }
    usage
}

/// The current resident set of `pid`, MiB (`/proc/PID/statm`); `None` where unreadable.
pub fn rss_mib(pid: u32) -> Option<f64> {
    let statm = std::fs::read_to_string(format!("/proc/{pid}/statm")).ok()?;
    let pages: u64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    // SAFETY: sysconf only reads a system constant.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    Some(pages as f64 * page.max(1) as f64 / (1024.0 * 1024.0))
}

/// The pipeline's nodes now; an error names the prefix.
pub fn nodes(transport: &TransportConfig) -> anyhow::Result<Vec<NodeInfo>> {
    list_nodes(transport).map_err(|e| {
        anyhow::anyhow!(
            "transport.prefix `{}`: cannot list the pipeline's nodes: {e}",
            transport.prefix
        )
    })
}

/// The supervisor's pid among `nodes` (its node is `flowssc-supervisor`), if it is alive.
pub fn supervisor_pid(nodes: &[NodeInfo]) -> Option<u32> {
    nodes
        .iter()
        .find(|n| n.alive && n.name == "flowssc-supervisor")
        .map(|n| n.pid as u32)
}

/// Whether `pid` holds a live node among `nodes`.
pub fn is_alive(nodes: &[NodeInfo], pid: u32) -> bool {
    nodes.iter().any(|n| n.alive && n.pid as u32 == pid)
}

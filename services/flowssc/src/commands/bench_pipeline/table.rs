//! The human table of a [`BenchReport`] (the default output of `flowssc bench pipeline`).

use std::fmt::Write as _;

use flowssc_wire::Stage;

use super::report::BenchReport;
use super::setup::HOPS;

impl BenchReport {
    /// The human table.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = self.write_table(&mut s);
        s
    }

    fn write_table(&self, s: &mut String) -> std::fmt::Result {
        writeln!(
            s,
            "flowssc bench pipeline: cpu {}, kernel path {}, model {}, {} frames per layout (after {} warm-up), input {}",
            self.cpu,
            self.isa,
            self.model,
            self.frames_requested,
            self.warmup,
            if self.targets.rate_hz > 0.0 {
                format!("paced at {} Hz", self.targets.rate_hz)
            } else {
                "unpaced".to_owned()
            }
        )?;
        writeln!(
            s,
            "\n{:<11} {:>6} {:>5} {:>7} {:>7}  {:<30} {:>9}  per-stage p50 ms (ingest/coarse/refine/decode)",
            "layout", "frames", "drops", "fps", "steady", "e2e ms p50/p90/p99/max", "1st frame"
        )?;
        for l in &self.layouts {
            let e = &l.e2e_ms;
            let st: Vec<String> = Stage::ALL
                .iter()
                .map(|st| format!("{:.1}", l.stages[st.name()].p50))
                .collect();
            writeln!(
                s,
                "{:<11} {:>6} {:>5} {:>7.2} {:>7.2}  {:<30} {:>9}  {}",
                l.name,
                l.frames,
                l.dropped.total,
                l.throughput_fps,
                l.steady_fps,
                format!("{:.1}/{:.1}/{:.1}/{:.1}", e.p50, e.p90, e.p99, e.max),
                l.first_frame_e2e_ms
                    .map_or("-".to_owned(), |ms| format!("{ms:.1}")),
                st.join("/")
            )?;
        }
        writeln!(
            s,
            "\ntransport overhead per hop, ms min / p50 / max (previous stage end -> next stage start)"
        )?;
        writeln!(
            s,
            "{:<8} {:>12} {:>26} {:>26}",
            "hop", "payload", "pipelined (shm)", "copying (socket)"
        )?;
        for (i, (service, _, _)) in HOPS.iter().enumerate() {
            let cell = |name| {
                self.layouts
                    .iter()
                    .find(|l| l.name == name)
                    .and_then(|l| l.hops.get(i))
                    .map_or("-".to_owned(), |h| {
                        let o = &h.overhead_ms;
                        format!("{:.3} / {:.3} / {:.3}", o.min, o.p50, o.max)
                    })
            };
            let bytes = self
                .layouts
                .iter()
                .find_map(|l| l.hops.get(i))
                .map_or(0, |h| h.payload_bytes);
            writeln!(
                s,
                "{:<8} {:>12} {:>26} {:>26}",
                service,
                bytes_text(bytes),
                cell("pipelined"),
                cell("copying")
            )?;
        }
        writeln!(s, "\nprocesses: layout role pid cpu_s util peak_rss_MiB")?;
        for l in &self.layouts {
            for p in &l.processes {
                writeln!(
                    s,
                    "  {:<11} {:<8} {:>7} {:>7.2} {:>5.2} {:>8.1}",
                    l.name, p.role, p.pid, p.cpu_s, p.cpu_utilisation, p.peak_rss_mib
                )?;
            }
        }
        for l in &self.layouts {
            if let Some(run) = &l.run_report {
                writeln!(s, "\nsupervisor report ({}):\n{run}", l.name)?;
            }
            if l.dropped.total > 0 {
                writeln!(s, "dropped ({}): {:?}", l.name, l.dropped.reasons)?;
            }
            if let Some(m) = &l.shared_memory {
                writeln!(
                    s,
                    "\nshared memory ({}): footprint {} ({}); /dev/shm peak {} files, {} in size, {} allocated; left after shutdown: {} files",
                    l.name,
                    bytes_text(m.footprint_bytes),
                    m.per_service
                        .iter()
                        .map(|(k, v)| format!("{k} {}", bytes_text(*v)))
                        .collect::<Vec<_>>()
                        .join(", "),
                    m.files_peak,
                    bytes_text(m.file_bytes_peak),
                    bytes_text(m.file_allocated_bytes_peak),
                    m.files_left
                )?;
            }
        }
        let t = &self.targets;
        writeln!(s, "\ntargets (reported, not asserted):")?;
        writeln!(
            s,
            "  transport overhead / frame time: {:.4} at the p50, {:.4} at the min (target <= 0.01)",
            t.transport_overhead_over_frame_time, t.transport_overhead_min_over_frame_time
        )?;
        writeln!(
            s,
            "  pipelined steady rate / (cores {} / stage CPU {:.3} s per frame = {:.2} fps): {:.2} (target >= 0.9; {:.2} with the pipeline's fill)",
            t.cores,
            t.stage_cpu_s_per_frame,
            t.ideal_fps,
            t.pipelined_over_ideal,
            t.pipelined_throughput_over_ideal
        )?;
        let input = if t.rate_hz > 0.0 {
            format!("steady input at {} Hz", t.rate_hz)
        } else {
            "unpaced input; use --rate for steady input".to_owned()
        };
        writeln!(
            s,
            "  pipelined e2e p99 / p50: {:.2} (target <= 1.2; {input})",
            t.e2e_p99_over_p50
        )
    }
}

fn bytes_text(b: u64) -> String {
    match b {
        b if b >= 1 << 20 => format!("{:.2} MiB", b as f64 / (1 << 20) as f64),
        b if b >= 1 << 10 => format!("{:.1} KiB", b as f64 / 1024.0),
        b => format!("{b} B"),
    }
}

//! What the benchmark ran on: the CPU, its logical CPUs and memory, and how fast memory
//! streams at a given thread count (a bound on what threads can gain in stages that stream
//! their arrays through memory rather than cache).

use rayon::prelude::*;
use serde::Serialize;

#[derive(Clone, Debug, Serialize)]
pub struct Machine {
    /// The CPU's model name (`/proc/cpuinfo`), or "unknown".
    pub cpu: String,
    pub logical_cpus: usize,
    /// Total memory, GiB (`/proc/meminfo`).
    pub memory_gib: Option<f64>,
}

impl Machine {
    pub fn describe() -> Self {
        let cpu = std::fs::read_to_string("/proc/cpuinfo")
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("model name"))
                    .and_then(|l| l.split_once(':'))
                    .map(|(_, v)| v.trim().to_string())
            })
            .unwrap_or_else(|| "unknown".into());
        let memory_gib = total_memory().map(|b| b as f64 / (1u64 << 30) as f64);
        Self {
            cpu,
            logical_cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            memory_gib,
        }
    }

    /// `CPU, N logical CPUs, M GiB`.
    pub fn line(&self) -> String {
        let mem = self
            .memory_gib
            .map_or_else(String::new, |m| format!(", {m:.0} GiB"));
        format!("{}, {} logical CPUs{mem}", self.cpu, self.logical_cpus)
    }
}

/// Total memory of this machine from /proc/meminfo, bytes (None where unknown): what
/// `powder run` and `powder bench` refuse to exceed.
pub fn total_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// Values per array of [`triad_gbps`]: 64 MiB of f64 each, well beyond any cache.
pub const TRIAD_LEN: usize = 8 << 20;

/// Memory bandwidth, GB/s, of the STREAM triad `a = b + s c` on `len` values per array with
/// `threads` rayon threads (read 2, write 1, counted as 3 x 8 bytes a value): the best of
/// `rounds`. None if the pool cannot be built.
pub fn triad_gbps(threads: usize, len: usize, rounds: usize) -> Option<f64> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .ok()?;
    pool.install(|| {
        // Written in parallel first, so that the pages sit where the threads run.
        let mut a = vec![0.0f64; len];
        let b: Vec<f64> = (0..len).into_par_iter().map(|i| i as f64).collect();
        let c: Vec<f64> = (0..len).into_par_iter().map(|i| (len - i) as f64).collect();
        let mut best = f64::INFINITY;
        for r in 0..rounds.max(1) {
            let s = 0.5 + r as f64;
            let t = std::time::Instant::now();
            a.par_iter_mut()
                .zip(b.par_iter().zip(c.par_iter()))
                .with_min_len(1 << 14)
                .for_each(|(a, (b, c))| *a = b + s * c);
            best = best.min(t.elapsed().as_secs_f64());
            std::hint::black_box(&a);
        }
        (best > 0.0).then(|| (3 * 8 * len) as f64 / best / 1e9)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_machine_has_a_name_and_at_least_one_cpu() {
        let m = Machine::describe();
        assert!(!m.cpu.is_empty());
        assert!(m.logical_cpus >= 1);
        assert!(m.line().contains("logical CPUs"), "{}", m.line());
    }

    #[test]
    fn the_triad_reports_a_finite_bandwidth() {
        for threads in [1, 2] {
            let g = triad_gbps(threads, 1 << 16, 2).unwrap();
            assert!(g.is_finite() && g > 0.0, "{threads} threads: {g}");
        }
    }
}

//! Helpers shared by the bench binaries.

/// Peak resident set size (VmHWM) of a running process, KiB; 0 if it cannot be read.
pub fn peak_rss_kib(pid: u32) -> u64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        })
        .unwrap_or(0)
}

/// Starts `hedpf serve` on a free loopback port over `data_dir`; the child and its base URL.
pub fn spawn_server(data_dir: &std::path::Path) -> std::io::Result<(std::process::Child, String)> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")?
        .local_addr()?
        .port();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_hedpf"))
        .args([
            "serve",
            "--bind",
            &format!("127.0.0.1:{port}"),
            "--data-dir",
        ])
        .arg(data_dir)
        .env("HEDPF_LOG", "warn")
        .stdout(std::process::Stdio::null())
        .spawn()?;
    Ok((child, format!("http://127.0.0.1:{port}")))
}

//! `gentrack monitor`'s terminal view in a real terminal: tmux on a server of the test's own,
//! driven by send-keys and read back by capture-pane.

use std::process::Command;
use std::time::{Duration, Instant};

/// A detached tmux session running one command in a window of a given size; the server (a
/// socket of its own) goes with it.
pub struct Tmux {
    socket: String,
}

impl Tmux {
    /// Starts `command` in a `width` x `height` window. The command runs under `sh`, which prints
    /// `exited <status>` when it ends and then keeps the pane open, so the status can be read.
    pub fn start(name: &str, width: u16, height: u16, command: &str) -> Tmux {
        let t = Tmux {
            socket: format!("gentrack-{name}-{}", std::process::id()),
        };
        let wrapped = format!("{command}; echo \"exited $?\"; sleep 3600");
        t.run(&[
            "new-session",
            "-d",
            "-s",
            "view",
            "-x",
            &width.to_string(),
            "-y",
            &height.to_string(),
            &wrapped,
        ]);
        t
    }

    fn run(&self, args: &[&str]) -> String {
        let out = Command::new("tmux")
            .args(["-L", &self.socket])
            .args(args)
            // The monitor draws for the terminal tmux emulates, not for the test's own.
            .env("TERM", "xterm-256color")
            .output()
            .expect("tmux runs (the integration suite needs it: apt-get install tmux)");
        assert!(
            out.status.success(),
            "tmux {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    /// The visible screen, one string per row.
    pub fn screen(&self) -> Vec<String> {
        self.run(&["capture-pane", "-p", "-t", "view"])
            .lines()
            .map(str::to_owned)
            .collect()
    }

    /// Waits until the screen holds `needle` (a hung view fails the test, with the screen).
    pub fn wait_for(&self, needle: &str, within: Duration) -> Vec<String> {
        self.wait_until(|s| s.iter().any(|l| l.contains(needle)), needle, within)
    }

    /// Waits until `ready` holds of the screen.
    pub fn wait_until(
        &self,
        ready: impl Fn(&[String]) -> bool,
        what: &str,
        within: Duration,
    ) -> Vec<String> {
        let start = Instant::now();
        loop {
            let screen = self.screen();
            if ready(&screen) {
                return screen;
            }
            assert!(
                start.elapsed() < within,
                "{what}: not on the screen within {within:?}:\n{}",
                screen.join("\n")
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    pub fn keys(&self, keys: &str) {
        self.run(&["send-keys", "-t", "view", keys]);
    }

    pub fn resize(&self, width: u16, height: u16) {
        self.run(&[
            "resize-window",
            "-t",
            "view",
            "-x",
            &width.to_string(),
            "-y",
            &height.to_string(),
        ]);
    }
}

impl Tmux {
    /// The pid of the pane's command (the `sh` that runs it).
    pub fn pane_pid(&self) -> u32 {
        self.run(&["list-panes", "-t", "view", "-F", "#{pane_pid}"])
            .trim()
            .parse()
            .expect("a pid")
    }

    /// Closes the terminal: the server goes, and with it the pane's pty.
    pub fn close(&self) {
        self.run(&["kill-server"]);
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        let _ = Command::new("tmux")
            .args(["-L", &self.socket, "kill-server"])
            .output();
    }
}

fn alive(pid: u32) -> bool {
    std::path::Path::new(&format!("/proc/{pid}")).exists()
        && !std::fs::read_to_string(format!("/proc/{pid}/stat"))
            .is_ok_and(|s| s.split_whitespace().nth(2) == Some("Z"))
}

/// A monitor whose terminal is closed under it ends, rather than spinning on the dead terminal
/// (a hung-up pty reads as an endless end-of-file).
#[test]
fn a_monitor_ends_when_its_terminal_closes() {
    let set = format!("hangup-{}", std::process::id());
    let monitor = format!("{} monitor --set {set}", env!("CARGO_BIN_EXE_gentrack"));
    let view = Tmux::start("hangup", 100, 30, &monitor);
    view.wait_for("no coordinator heard yet", Duration::from_secs(20));
    let sh = view.pane_pid();
    let children = std::fs::read_to_string(format!("/proc/{sh}/task/{sh}/children")).unwrap();
    let pid: u32 = children
        .split_whitespace()
        .next()
        .expect("the monitor under the pane's sh")
        .parse()
        .unwrap();
    assert!(alive(pid));
    view.close();
    let start = Instant::now();
    while alive(pid) {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "the monitor (pid {pid}) outlived its terminal"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

//! A minimal W3C WebDriver client for `chromedriver` (Debian's `chromium-driver`), over the raw
//! HTTP client of this folder: start the driver, open a headless Chromium session, navigate, run
//! scripts, take screenshots, read the browser's console log.

use super::{request, Response};
use serde_json::{json, Value};
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The marker of a skip for want of a browser; `.ci/run` fails on it when Chromium and
/// chromedriver are installed.
pub const NO_BROWSER: &str = "no browser";

/// The Chromium and chromedriver executables (`$CRANIO_CHROMIUM` / `$CRANIO_CHROMEDRIVER`, else
/// Debian's paths), or the reason (starting with [`NO_BROWSER`]) they cannot be used.
pub fn browser_paths() -> Result<(PathBuf, PathBuf), String> {
    let find = |variable: &str, default: &str| {
        let path = std::env::var_os(variable)
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(default));
        if path.exists() {
            Ok(path)
        } else {
            Err(format!(
                "{NO_BROWSER}: {} is absent (install Debian's chromium and chromium-driver, or \
                 set {variable})",
                path.display()
            ))
        }
    };
    Ok((
        find("CRANIO_CHROMIUM", "/usr/bin/chromium")?,
        find("CRANIO_CHROMEDRIVER", "/usr/bin/chromedriver")?,
    ))
}

/// A chromedriver process with one headless Chromium session; both end when dropped.
pub struct Browser {
    driver: Child,
    address: SocketAddr,
    session: String,
    _profile: tempfile::TempDir,
}

/// A free local TCP port (bound then released).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// Whether /dev/shm is a tmpfs of at least 1 GiB (its `size=` in /proc/mounts).
fn has_large_dev_shm() -> bool {
    let mounts = std::fs::read_to_string("/proc/mounts").unwrap_or_default();
    let size = mounts
        .lines()
        .filter(|line| line.split_whitespace().nth(1) == Some("/dev/shm"))
        .flat_map(|line| {
            line.split([' ', ','])
                .map(str::to_owned)
                .collect::<Vec<_>>()
        })
        .find_map(|option| {
            let kib = option
                .strip_prefix("size=")?
                .strip_suffix('k')?
                .parse::<u64>()
                .ok()?;
            Some(kib * 1024)
        });
    size.is_some_and(|bytes| bytes >= 1 << 30)
}

impl Browser {
    /// Starts chromedriver and a headless Chromium (SwiftShader WebGL, fresh profile).
    pub fn start(chromium: &Path, chromedriver: &Path) -> Browser {
        let port = free_port();
        let driver = Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("chromedriver starts");
        let address: SocketAddr = ([127, 0, 0, 1], port).into();
        let profile = tempfile::tempdir().expect("a profile folder");
        let mut browser = Browser {
            driver,
            address,
            session: String::new(),
            _profile: profile,
        };
        let deadline = Instant::now() + Duration::from_secs(20);
        while browser.call("GET", "/status", None).is_none() {
            assert!(Instant::now() < deadline, "chromedriver did not start");
            std::thread::sleep(Duration::from_millis(100));
        }
        let args = [
            "--headless",
            "--no-sandbox",
            "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader",
            "--disable-gpu-sandbox",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--window-size=1100,750",
        ]
        .iter()
        .map(|a| a.to_string())
        // A small /dev/shm (containers) cannot hold Chromium's shared memory; then it goes to
        // /tmp.
        .chain((!has_large_dev_shm()).then(|| "--disable-dev-shm-usage".to_owned()))
        .chain([format!(
            "--user-data-dir={}",
            browser._profile.path().display()
        )])
        .collect::<Vec<_>>();
        let capabilities = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {"binary": chromium.display().to_string(), "args": args},
            "goog:loggingPrefs": {"browser": "ALL"},
            "timeouts": {"script": 30000, "pageLoad": 30000},
        }}});
        let session = browser.command("POST", "/session", Some(capabilities));
        browser.session = session["sessionId"]
            .as_str()
            .expect("a session id")
            .to_owned();
        browser
    }

    /// One HTTP call to the driver; `None` if it did not answer.
    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Option<Response> {
        let body = body.map(|b| b.to_string()).unwrap_or_default();
        request(
            self.address,
            method,
            path,
            &["Content-Type: application/json"],
            body.as_bytes(),
        )
    }

    /// A WebDriver command's `value`.
    ///
    /// # Panics
    /// If the driver does not answer or reports an error.
    fn command(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let response = self
            .call(method, path, body)
            .unwrap_or_else(|| panic!("chromedriver did not answer {method} {path}"));
        let value: Value = serde_json::from_slice(&response.body)
            .unwrap_or_else(|e| panic!("{method} {path}: {e}: {}", response.text()));
        assert_eq!(response.status, 200, "{method} {path}: {value}");
        value["value"].clone()
    }

    fn session_command(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let path = format!("/session/{}{path}", self.session);
        self.command(method, &path, body)
    }

    pub fn navigate(&self, url: &str) {
        self.session_command("POST", "/url", Some(json!({"url": url})));
    }

    /// Runs `script` (a function body; `return` gives the result).
    pub fn execute(&self, script: &str) -> Value {
        self.session_command(
            "POST",
            "/execute/sync",
            Some(json!({"script": script, "args": []})),
        )
    }

    /// Runs `script` (a function body that ends by calling `done(result)`), waiting for it.
    pub fn execute_async(&self, script: &str) -> Value {
        let script = format!("const done = arguments[arguments.length - 1];\n{script}");
        self.session_command(
            "POST",
            "/execute/async",
            Some(json!({"script": script, "args": []})),
        )
    }

    /// The WebDriver id of the element matched by `css`.
    fn element(&self, css: &str) -> String {
        let element = self.session_command(
            "POST",
            "/element",
            Some(json!({"using": "css selector", "value": css})),
        );
        element
            .as_object()
            .and_then(|o| o.values().next())
            .and_then(Value::as_str)
            .expect("an element id")
            .to_owned()
    }

    /// Types `text` into the element matched by `css` (for a file input: the file's path).
    pub fn send_keys(&self, css: &str, text: &str) {
        let id = self.element(css);
        self.session_command(
            "POST",
            &format!("/element/{id}/value"),
            Some(json!({"text": text})),
        );
    }

    /// A PNG screenshot of the element matched by `css`.
    pub fn element_screenshot(&self, css: &str) -> Vec<u8> {
        let id = self.element(css);
        let data = self.session_command("GET", &format!("/element/{id}/screenshot"), None);
        base64_decode(data.as_str().expect("base64 PNG"))
    }

    /// A PNG screenshot of the page.
    pub fn screenshot(&self) -> Vec<u8> {
        let data = self.session_command("GET", "/screenshot", None);
        base64_decode(data.as_str().expect("base64 PNG"))
    }

    /// The browser's console messages since the last call (`level`, `message`).
    pub fn console_log(&self) -> Vec<(String, String)> {
        let entries = self.session_command("POST", "/se/log", Some(json!({"type": "browser"})));
        entries
            .as_array()
            .map(|entries| {
                entries
                    .iter()
                    .map(|e| {
                        (
                            e["level"].as_str().unwrap_or("").to_owned(),
                            e["message"].as_str().unwrap_or("").to_owned(),
                        )
                    })
                    .collect()
            })
            .unwrap_or_default()
    }
}

impl Browser {
    /// Sets how long one [`Browser::execute_async`] may run (the session starts with 30 s).
    pub fn set_script_timeout(&self, milliseconds: u64) {
        let path = format!("/session/{}/timeouts", self.session);
        self.command("POST", &path, Some(json!({ "script": milliseconds })));
    }

    /// Kills the browser (SIGKILL to the Chromium processes chromedriver started, as a crash or
    /// `kill -9` would): its connections close without a word. Returns how many were killed.
    pub fn kill_browser(&mut self) -> usize {
        let driver = self.driver.id().to_string();
        let children: Vec<String> = std::fs::read_dir("/proc")
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|entry| {
                let pid = entry.file_name().to_string_lossy().into_owned();
                let stat = std::fs::read_to_string(entry.path().join("stat")).ok()?;
                // pid (comm) state ppid …: the fields after the last ')'.
                let ppid = stat
                    .rsplit_once(')')?
                    .1
                    .split_whitespace()
                    .nth(1)?
                    .to_owned();
                (ppid == driver).then_some(pid)
            })
            .collect();
        for pid in &children {
            let _ = Command::new("kill").args(["-9", pid]).status();
        }
        // The session died with the browser.
        self.session.clear();
        children.len()
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.session.is_empty() {
            let path = format!("/session/{}", self.session);
            let _ = self.call("DELETE", &path, None);
        }
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

/// Standard base64 (with padding) to bytes.
///
/// # Panics
/// On a character outside the alphabet.
fn base64_decode(text: &str) -> Vec<u8> {
    let value = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => (c - b'A') as u32,
            b'a'..=b'z' => (c - b'a') as u32 + 26,
            b'0'..=b'9' => (c - b'0') as u32 + 52,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        }
    };
    let symbols: Vec<u8> = text.bytes().filter(|&c| c != b'=' && c > b' ').collect();
    let mut out = Vec::with_capacity(symbols.len() * 3 / 4);
    for chunk in symbols.chunks(4) {
        let bits = chunk
            .iter()
            .enumerate()
            .fold(0u32, |acc, (i, &c)| acc | (value(c) << (18 - 6 * i)));
        out.extend_from_slice(&bits.to_be_bytes()[1..chunk.len()]);
    }
    out
}

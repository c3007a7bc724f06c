//! Headless Chromium, for `osprey review --png` and the report's browser test: the shell
//! side of the review (it starts a process; the report itself is built without one).
//!
//! Why Chromium for PNGs rather than a Rust SVG rasteriser: the PNG is then exactly what a
//! reader of the HTML report sees, it adds no crate to the build, and the browser test needs
//! Chromium anyway. The flags are the ones that work on a closed network (no background
//! connections, no sandbox as root, a fresh profile per run).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

#[derive(Debug, thiserror::Error)]
pub enum BrowserError {
    #[error(
        "chromium not found (looked for $OSPREY_CHROMIUM, /usr/bin/chromium, chromium, chromium-browser); install it (Debian: apt-get install chromium) or open the HTML report instead"
    )]
    NotFound,
    #[error("cannot run {}", path.display())]
    Spawn {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot make a temporary profile directory")]
    Profile(#[source] std::io::Error),
    #[error("chromium failed ({status}): {stderr}")]
    Failed { status: String, stderr: String },
}

/// A Chromium binary.
#[derive(Debug, Clone)]
pub struct Chromium {
    pub path: PathBuf,
}

fn on_path(name: &str) -> Option<PathBuf> {
    let paths = std::env::var_os("PATH")?;
    std::env::split_paths(&paths)
        .map(|d| d.join(name))
        .find(|p| p.is_file())
}

impl Chromium {
    /// `$OSPREY_CHROMIUM`, else `/usr/bin/chromium`, else `chromium` / `chromium-browser`
    /// on `PATH`.
    pub fn find() -> Result<Self, BrowserError> {
        if let Some(p) = std::env::var_os("OSPREY_CHROMIUM") {
            let p = PathBuf::from(p);
            return if p.is_file() {
                Ok(Self { path: p })
            } else {
                Err(BrowserError::NotFound)
            };
        }
        let fixed = PathBuf::from("/usr/bin/chromium");
        if fixed.is_file() {
            return Ok(Self { path: fixed });
        }
        on_path("chromium")
            .or_else(|| on_path("chromium-browser"))
            .map(|path| Self { path })
            .ok_or(BrowserError::NotFound)
    }

    /// Run headless on `page` with `extra` flags and a fresh profile.
    pub fn run(&self, page: &Path, extra: &[String]) -> Result<Output, BrowserError> {
        let profile = std::env::temp_dir().join(format!(
            "osprey-chromium-{}-{}",
            std::process::id(),
            crate::log::writer::unix_now_ns()
        ));
        std::fs::create_dir_all(&profile).map_err(BrowserError::Profile)?;
        let abs = std::fs::canonicalize(page).unwrap_or_else(|_| page.to_path_buf());
        let out = Command::new(&self.path)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--hide-scrollbars",
                "--allow-file-access-from-files",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .args(extra)
            .arg(format!("file://{}", abs.display()))
            .output()
            .map_err(|source| BrowserError::Spawn {
                path: self.path.clone(),
                source,
            });
        let _ = std::fs::remove_dir_all(&profile);
        out
    }

    /// A `w`×`h` screenshot of `page` into `png`.
    pub fn screenshot(&self, page: &Path, png: &Path, w: u32, h: u32) -> Result<(), BrowserError> {
        let out = self.run(
            page,
            &[
                format!("--window-size={w},{h}"),
                format!("--screenshot={}", png.display()),
            ],
        )?;
        if !out.status.success() || !png.is_file() {
            return Err(BrowserError::Failed {
                status: out.status.to_string(),
                stderr: String::from_utf8_lossy(&out.stderr)
                    .lines()
                    .rev()
                    .take(5)
                    .collect::<Vec<_>>()
                    .join(" | "),
            });
        }
        Ok(())
    }
}

/// The `width` and `height` attributes of an SVG's root element.
pub fn svg_size(svg: &str) -> Option<(u32, u32)> {
    let head = svg.get(..svg.find('>')?)?;
    let attr = |name: &str| -> Option<u32> {
        let at = head.find(&format!(" {name}=\""))? + name.len() + 3;
        let rest = head.get(at..)?;
        let v = rest.get(..rest.find('"')?)?;
        v.parse::<f64>().ok().map(|x| x.ceil() as u32)
    };
    Some((attr("width")?, attr("height")?))
}

/// A page that holds one SVG at the page's origin (for a screenshot of exactly it).
pub fn svg_page(svg: &str) -> String {
    format!(
        "<!DOCTYPE html><html><head><meta charset=\"utf-8\"><style>html,body{{margin:0;padding:0;background:#fff}}svg{{display:block}}</style></head><body>{svg}</body></html>"
    )
}

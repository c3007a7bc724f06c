//! The flight-log writer: a bounded queue in front of a thread that owns the file.
//!
//! The flight path calls [`LogSender::tick`] / [`LogSender::event`], which `try_send` into
//! a `std::sync::mpsc::sync_channel` whose slots are allocated once: a full queue is counted
//! and the record dropped, so the tick never waits on the disk. The writer thread encodes
//! the records as JSON (`channels`), hands them to the `foxglove` crate's MCAP writer
//! (zstd chunks), and finishes the chunk and flushes the file at least every
//! [`LogOptions::flush_interval`] of wall time (default 0.5 s, so a killed process loses
//! under a second). With `sync_on_flush` each flush also `fdatasync`s, so a power cut
//! loses no more than a kill.
//!
//! Chunks are built in memory and written whole (`disable_seeking`): a killed process
//! leaves the file ending at a chunk boundary or inside the one chunk being written, and the
//! reader recovers everything before it.
//!
//! Metadata records: `osprey` (written and flushed first: git revision, scenario, model
//! sha256, the flight-clock → UTC offset, the effective config as TOML) and `osprey.end`
//! (written at close: counts of what was written and dropped, plus whatever the caller of
//! [`FlightLog::finish_with`] adds — the runtime's `run.*` counters). A log without
//! `osprey.end` was not closed.
//!
//! Why `foxglove` and not the `mcap` crate directly: foxglove wraps the same `mcap` writer
//! and covers what the log needs (schemas, chunk flush, metadata). One limit: its sink
//! reports a failing write only from `flush` (per-message errors go to `tracing`), so write
//! failures are counted per flush, not per message.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{self, BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use foxglove::{
    ChannelBuilder, Context, McapCompression, McapWriteOptions, McapWriterHandle, PartialMetadata,
    RawChannel, Schema,
};

use super::channels::{self, CHANNELS, ClockMap, EVENTS};

/// Writer channel index of `/tf` (after the JSON channels of `CHANNELS`).
const TF: usize = CHANNELS.len();
/// Writer channel index of `/scene`.
const SCENE: usize = CHANNELS.len() + 1;

/// The writer's channels as the live server serves them (same topics, encodings, schemas).
fn live_channels(raw: &[Arc<RawChannel>]) -> Vec<super::live::LiveChannel> {
    raw.iter()
        .map(|c| super::live::LiveChannel {
            topic: c.topic().to_string(),
            message_encoding: c.message_encoding().to_string(),
            schema: c.schema().cloned(),
        })
        .collect()
}
use super::record::{Event, Tick};
use super::scene::{self, Scene, SceneSpec};
use crate::time::{Clock, Stamp};

/// Version of the log layout (channels and metadata keys); bump when either changes.
pub const FORMAT_VERSION: &str = "1";
/// Name of the metadata record written at open.
pub const META_OPEN: &str = "osprey";
/// Name of the metadata record written at close.
pub const META_END: &str = "osprey.end";

/// How the writer behaves. Not part of the user config: these are engineering limits.
#[derive(Debug, Clone)]
pub struct LogOptions {
    /// Queue capacity, in records (ticks and events). 1024 is 8.5 s at 120 Hz.
    pub queue_len: usize,
    /// Longest wall time between chunk flushes.
    pub flush_interval: Duration,
    /// Finish a chunk early, at the next tick boundary, once this many message bytes
    /// (uncompressed) are in it.
    pub chunk_size_bytes: u64,
    /// `fdatasync` at every flush.
    pub sync_on_flush: bool,
    /// Serve the channels live as well (`--live`; see `log::live`).
    pub live: Option<super::live::LiveOptions>,
}

impl Default for LogOptions {
    fn default() -> Self {
        Self {
            queue_len: 1024,
            flush_interval: Duration::from_millis(500),
            chunk_size_bytes: 4 << 20,
            sync_on_flush: true,
            live: None,
        }
    }
}

/// What the log says about the flight as a whole.
#[derive(Debug, Clone, PartialEq)]
pub struct LogMetadata {
    pub scenario: String,
    /// The effective configuration, as TOML.
    pub config_toml: String,
    /// sha256 of the policy model file, hex (`None` if no model was loaded).
    pub model_sha256: Option<String>,
    pub git_rev: String,
    /// `fast`, `wire` or `real`.
    pub mode: String,
    /// Anything else worth keeping (seed, vehicle file, …).
    pub extra: BTreeMap<String, String>,
    /// The geometry of the 3-D scene (`/tf`, `/scene`).
    pub scene: SceneSpec,
}

impl LogMetadata {
    /// Metadata for a flight with this configuration; the git revision is this binary's.
    pub fn new(
        scenario: &str,
        mode: &str,
        config: &crate::config::Config,
        model_sha256: Option<String>,
    ) -> Result<Self, LogError> {
        Ok(Self {
            scenario: scenario.to_string(),
            config_toml: config.to_toml_string().map_err(LogError::Config)?,
            model_sha256,
            git_rev: crate::GIT_REV.to_string(),
            mode: mode.to_string(),
            extra: BTreeMap::new(),
            scene: SceneSpec::from_config(config),
        })
    }

    fn to_map(&self, clock: ClockMap, created_unix_ns: u64) -> BTreeMap<String, String> {
        let mut m = self.extra.clone();
        m.insert("format_version".into(), FORMAT_VERSION.into());
        m.insert("osprey_version".into(), crate::VERSION.into());
        m.insert("git_rev".into(), self.git_rev.clone());
        m.insert("scenario".into(), self.scenario.clone());
        m.insert("mode".into(), self.mode.clone());
        m.insert(
            "model_sha256".into(),
            self.model_sha256.clone().unwrap_or_default(),
        );
        m.insert("config_toml".into(), self.config_toml.clone());
        m.insert("clock_offset_ns".into(), clock.offset_ns.to_string());
        m.insert("created_utc".into(), utc_iso8601(created_unix_ns));
        m
    }
}

/// sha256 of a file, lowercase hex (for `LogMetadata::model_sha256`).
pub fn sha256_file(path: &Path) -> io::Result<String> {
    use sha2::{Digest, Sha256};
    use std::io::Read;
    let mut f = File::open(path)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        h.update(buf.get(..n).unwrap_or(&[]));
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

/// The pairing of a flight-clock stamp with UTC that maps every later stamp onto UTC
/// (MCAP log times are UTC nanoseconds; Foxglove shows them as dates).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockEpoch {
    pub stamp: Stamp,
    pub unix_ns: u64,
}

impl ClockEpoch {
    /// Read `clock` and the system clock together.
    pub fn now(clock: &dyn Clock) -> Self {
        Self {
            stamp: clock.now(),
            unix_ns: unix_now_ns(),
        }
    }

    fn map(&self) -> ClockMap {
        ClockMap {
            offset_ns: i128::from(self.unix_ns) - i128::from(self.stamp.ns),
        }
    }
}

pub fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// `YYYY-MM-DDTHH:MM:SS.mmmZ`.
pub fn utc_iso8601(unix_ns: u64) -> String {
    let (y, mo, d, h, mi, s) = civil(unix_ns / 1_000_000_000);
    let ms = (unix_ns / 1_000_000) % 1000;
    format!("{y:04}-{mo:02}-{d:02}T{h:02}:{mi:02}:{s:02}.{ms:03}Z")
}

/// UTC calendar fields of a Unix time (H. Hinnant's `civil_from_days`).
fn civil(secs: u64) -> (i64, u32, u32, u32, u32, u32) {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let y = yoe + era * 400 + i64::from(m <= 2);
    (
        y,
        m,
        d,
        (rem / 3600) as u32,
        ((rem / 60) % 60) as u32,
        (rem % 60) as u32,
    )
}

/// The default file name, `<UTC time>-<scenario>.mcap` with the time as
/// `YYYYMMDDTHHMMSSZ` (no `:`, which some file systems refuse) and the scenario reduced to
/// `[A-Za-z0-9._-]`.
pub fn default_file_name(scenario: &str, unix_ns: u64) -> String {
    let (y, mo, d, h, mi, s) = civil(unix_ns / 1_000_000_000);
    let name: String = scenario
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                c
            } else {
                '_'
            }
        })
        .collect();
    let name = if name.is_empty() {
        "flight".into()
    } else {
        name
    };
    format!("{y:04}{mo:02}{d:02}T{h:02}{mi:02}{s:02}Z-{name}.mcap")
}

/// Why the log could not be opened or closed.
#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("cannot create flight-log directory {}", path.display())]
    CreateDir {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("cannot create flight log {}", path.display())]
    Create {
        path: PathBuf,
        #[source]
        source: io::Error,
    },
    #[error("flight log {}: MCAP writer failed", path.display())]
    Mcap {
        path: PathBuf,
        #[source]
        source: foxglove::FoxgloveError,
    },
    #[error("cannot serialise the effective config for the flight log")]
    Config(#[source] toml::ser::Error),
    #[error("cannot start the flight-log thread")]
    Spawn(#[source] io::Error),
    #[error("the flight-log thread panicked")]
    ThreadPanicked,
    #[error(transparent)]
    Live(#[from] super::live::LiveError),
    #[error(
        "flight-log directory {} cannot take {} MiB (full disk or read-only): refusing to fly without a log",
        path.display(),
        bytes >> 20
    )]
    NoRoom {
        path: PathBuf,
        bytes: u64,
        #[source]
        source: io::Error,
    },
}

/// Bytes [`check_room`] writes: several minutes of flight log (a 120 Hz log with the arm
/// runs at tens of kB/s after compression).
pub const ROOM_PROBE_BYTES: u64 = 4 << 20;

/// Before arming: make `dir` if missing and prove it takes `bytes` — write them to a scratch
/// file, sync, delete it. A full disk, a read-only mount or a directory that is not one fail
/// here, by name, instead of silently in flight. (Root ignores permission bits, so writing is
/// the only test that tells the truth.)
pub fn check_room(dir: &Path, bytes: u64) -> Result<(), LogError> {
    use std::io::Write as _;
    std::fs::create_dir_all(dir).map_err(|source| LogError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;
    let probe = dir.join(format!(".osprey-room-{}", std::process::id()));
    let no_room = |source| LogError::NoRoom {
        path: dir.to_path_buf(),
        bytes,
        source,
    };
    let result = (|| {
        let mut f = File::create(&probe)?;
        let block = vec![0u8; 64 << 10];
        let mut left = bytes;
        while left > 0 {
            let n = left.min(block.len() as u64) as usize;
            f.write_all(block.get(..n).unwrap_or(&block))?;
            left -= n as u64;
        }
        f.sync_all()
    })();
    let _ = std::fs::remove_file(&probe);
    result.map_err(no_room)
}

/// Why a record did not make it into the queue (it is counted either way).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Dropped {
    #[error("flight-log queue full")]
    QueueFull,
    #[error("flight-log writer has stopped")]
    WriterGone,
}

/// What a closed log holds.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogSummary {
    pub path: PathBuf,
    pub ticks_written: u64,
    pub ticks_dropped: u64,
    pub events_written: u64,
    pub events_dropped: u64,
    pub messages_written: u64,
    pub encode_errors: u64,
    pub flushes: u64,
    pub flush_errors: u64,
    pub bytes: u64,
    /// How the writer thread is scheduled (`osprey.end` key `writer_scheduling`): "normal",
    /// "left SCHED_FIFO" (the process was real time; the writer is not, see
    /// [`crate::runtime::sched`]), or why it could not leave.
    pub writer_scheduling: String,
    /// What the live server did (with `LogOptions::live`).
    pub live: Option<super::live::LiveSummary>,
}

// The tick travels by value on purpose: the queue's slots are allocated once, and boxing it
// would put an allocation on the flight path.
#[allow(clippy::large_enum_variant)]
enum Msg {
    Tick(Tick),
    Event(Event),
    /// Close, adding these entries to the `osprey.end` record.
    Close(BTreeMap<String, String>),
}

#[derive(Default)]
struct Counters {
    /// Records in the queue now (sent, not yet taken by the writer).
    queued: AtomicU64,
    ticks_dropped: AtomicU64,
    events_dropped: AtomicU64,
    writer_failed: AtomicBool,
}

/// The flight path's handle: cheap to clone, never blocks.
#[derive(Clone)]
pub struct LogSender {
    tx: SyncSender<Msg>,
    counters: Arc<Counters>,
}

impl LogSender {
    /// Queue one tick; drops and counts it if the queue is full.
    pub fn tick(&self, tick: &Tick) -> Result<(), Dropped> {
        match self.tx.try_send(Msg::Tick(*tick)) {
            Ok(()) => {
                self.counters.queued.fetch_add(1, Ordering::Relaxed);
                Ok(())
            }
            Err(e) => {
                self.counters.ticks_dropped.fetch_add(1, Ordering::Relaxed);
                Err(why(&e))
            }
        }
    }

    /// Queue one event; drops and counts it if the queue is full.
    pub fn event(&self, event: Event) -> Result<(), Dropped> {
        match self.tx.try_send(Msg::Event(event)) {
            Ok(()) => {
                self.counters.queued.fetch_add(1, Ordering::Relaxed);
                Ok(())
            }
            Err(e) => {
                self.counters.events_dropped.fetch_add(1, Ordering::Relaxed);
                Err(why(&e))
            }
        }
    }

    /// Records waiting for the writer (a rising number means the disk is falling behind).
    pub fn queued(&self) -> u64 {
        self.counters.queued.load(Ordering::Relaxed)
    }

    /// Ticks dropped so far.
    pub fn ticks_dropped(&self) -> u64 {
        self.counters.ticks_dropped.load(Ordering::Relaxed)
    }

    /// True once a flush has failed (disk full, device gone): the log is incomplete.
    pub fn writer_failed(&self) -> bool {
        self.counters.writer_failed.load(Ordering::Relaxed)
    }
}

fn why<T>(e: &TrySendError<T>) -> Dropped {
    match e {
        TrySendError::Full(_) => Dropped::QueueFull,
        TrySendError::Disconnected(_) => Dropped::WriterGone,
    }
}

/// An open flight log. [`FlightLog::finish`] closes it; dropping it closes it too.
pub struct FlightLog {
    sender: LogSender,
    thread: Option<JoinHandle<LogSummary>>,
    path: PathBuf,
    /// Where the live server listens (with `LogOptions::live`).
    live_addr: Option<std::net::SocketAddr>,
    live_watch: Option<super::live::LiveWatch>,
}

/// A `File` whose `flush` is `fdatasync` (when asked), so the chunk flush is durable.
struct SyncFile {
    file: File,
    sync: bool,
    bytes: u64,
}

impl Write for SyncFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        let n = self.file.write(buf)?;
        self.bytes += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> io::Result<()> {
        if self.sync {
            self.file.sync_data()?;
        }
        Ok(())
    }
}

impl Seek for SyncFile {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.file.seek(pos)
    }
}

type Handle = McapWriterHandle<BufWriter<SyncFile>>;

impl FlightLog {
    /// Create `dir/<UTC time>-<scenario>.mcap` (see [`default_file_name`]); `dir` is made if
    /// missing, and a name already taken gets a `-1`, `-2`, … suffix.
    pub fn create_in(
        dir: &Path,
        meta: &LogMetadata,
        epoch: ClockEpoch,
        opts: &LogOptions,
    ) -> Result<Self, LogError> {
        std::fs::create_dir_all(dir).map_err(|source| LogError::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
        let base = default_file_name(&meta.scenario, epoch.unix_ns);
        let stem = base.trim_end_matches(".mcap").to_string();
        let mut n = 0u32;
        loop {
            let name = if n == 0 {
                base.clone()
            } else {
                format!("{stem}-{n}.mcap")
            };
            match Self::create(&dir.join(name), meta, epoch, opts) {
                Err(LogError::Create { source, .. })
                    if source.kind() == io::ErrorKind::AlreadyExists && n < 1000 =>
                {
                    n += 1;
                }
                other => return other,
            }
        }
    }

    /// Create the log at `path` (which must not exist) and start its writer thread.
    pub fn create(
        path: &Path,
        meta: &LogMetadata,
        epoch: ClockEpoch,
        opts: &LogOptions,
    ) -> Result<Self, LogError> {
        let file = File::create_new(path).map_err(|source| LogError::Create {
            path: path.to_path_buf(),
            source,
        })?;
        let mcap_err = |source| LogError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let ctx = Context::new();
        let options = McapWriteOptions::new()
            .compression(Some(McapCompression::Zstd))
            // Chunks end only where the writer flushes, which is between records: a chunk
            // holds whole ticks, so a truncated log is truncated at a tick boundary.
            .chunk_size(None)
            .disable_seeking(true);
        let handle = ctx
            .mcap_writer_with_options(options)
            .create(BufWriter::with_capacity(
                1 << 16,
                SyncFile {
                    file,
                    sync: opts.sync_on_flush,
                    bytes: 0,
                },
            ))
            .map_err(mcap_err)?;
        let mut raw = Vec::with_capacity(CHANNELS.len());
        for spec in CHANNELS {
            let schema = serde_json::to_vec(&spec.json_schema()).unwrap_or_default();
            let ch = ChannelBuilder::new(spec.topic)
                .context(&ctx)
                .message_encoding("json")
                .schema(Schema::new(spec.schema_name, "jsonschema", schema))
                .build_raw()
                .map_err(mcap_err)?;
            raw.push(ch);
        }
        // The 3-D scene: the crate's protobuf schemas, written through raw channels like
        // the rest (indices TF and SCENE, after the JSON channels).
        for (topic, schema) in [
            (
                scene::TOPIC_TF,
                <foxglove::schemas::FrameTransforms as foxglove::Encode>::get_schema(),
            ),
            (
                scene::TOPIC_SCENE,
                <foxglove::schemas::SceneUpdate as foxglove::Encode>::get_schema(),
            ),
        ] {
            let mut b = ChannelBuilder::new(topic)
                .context(&ctx)
                .message_encoding("protobuf");
            if let Some(schema) = schema {
                b = b.schema(schema);
            }
            raw.push(b.build_raw().map_err(mcap_err)?);
        }
        let live = match &opts.live {
            Some(o) => Some(super::live::Live::start(o, &live_channels(&raw))?),
            None => None,
        };
        let clock = epoch.map();
        handle
            .write_metadata(META_OPEN, meta.to_map(clock, epoch.unix_ns))
            .map_err(mcap_err)?;
        handle.flush().map_err(mcap_err)?;

        let (tx, rx) = sync_channel(opts.queue_len.max(1));
        let counters = Arc::new(Counters::default());
        let writer = Writer {
            rx,
            handle: Some(handle),
            channels: raw,
            _ctx: ctx,
            scene: Scene::new(meta.scene.clone()),
            live,
            counters: counters.clone(),
            clock,
            flush_interval: opts.flush_interval,
            chunk_size_bytes: opts.chunk_size_bytes,
            chunk_bytes: 0,
            summary: LogSummary {
                path: path.to_path_buf(),
                ticks_written: 0,
                ticks_dropped: 0,
                events_written: 0,
                events_dropped: 0,
                messages_written: 0,
                encode_errors: 0,
                flushes: 1,
                flush_errors: 0,
                bytes: 0,
                writer_scheduling: String::new(),
                live: None,
            },
        };
        let live_addr = writer.live.as_ref().map(|l| l.addr());
        let live_watch = writer.live.as_ref().map(|l| l.watch());
        let thread = std::thread::Builder::new()
            .name("osprey-log".into())
            .spawn(move || writer.run())
            .map_err(LogError::Spawn)?;
        Ok(Self {
            sender: LogSender { tx, counters },
            thread: Some(thread),
            path: path.to_path_buf(),
            live_addr,
            live_watch,
        })
    }

    /// A handle for the flight path.
    pub fn sender(&self) -> LogSender {
        self.sender.clone()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The live server's address (the port chosen, for port 0), when serving.
    pub fn live_addr(&self) -> Option<std::net::SocketAddr> {
        self.live_addr
    }

    /// Block up to `limit` for a live client to subscribe (see `LiveOptions::wait_for_client`);
    /// `None` when not serving.
    pub fn wait_for_live_client(&self, limit: Duration) -> Option<bool> {
        self.live_watch.as_ref().map(|w| w.wait_for_client(limit))
    }

    /// Write what is queued, close the file (summary, footer) and report. Records sent after
    /// this (through leftover senders) are counted as dropped.
    pub fn finish(mut self) -> Result<LogSummary, LogError> {
        self.close(BTreeMap::new())
    }

    /// [`Self::finish`], with `run` added to the closing `osprey.end` record (the run's own
    /// counters, which only the caller has).
    pub fn finish_with(mut self, run: BTreeMap<String, String>) -> Result<LogSummary, LogError> {
        self.close(run)
    }

    fn close(&mut self, run: BTreeMap<String, String>) -> Result<LogSummary, LogError> {
        let Some(thread) = self.thread.take() else {
            return Err(LogError::ThreadPanicked);
        };
        // Blocking send: closing is off the flight path, and the writer is draining.
        let _ = self.sender.tx.send(Msg::Close(run));
        thread.join().map_err(|_| LogError::ThreadPanicked)
    }
}

impl Drop for FlightLog {
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.close(BTreeMap::new());
        }
    }
}

struct Writer {
    rx: Receiver<Msg>,
    handle: Option<Handle>,
    channels: Vec<Arc<RawChannel>>,
    // Channels hold only a weak reference to their context: keep it alive here.
    _ctx: Arc<Context>,
    scene: Scene,
    live: Option<super::live::Live>,
    counters: Arc<Counters>,
    clock: ClockMap,
    flush_interval: Duration,
    chunk_size_bytes: u64,
    chunk_bytes: u64,
    summary: LogSummary,
}

impl Writer {
    fn run(mut self) -> LogSummary {
        // Off real-time priority before any work: the writer's bursts must not hold a core
        // that the control loop and the I/O threads share at equal FIFO priority.
        self.summary.writer_scheduling = match crate::runtime::sched::leave_realtime() {
            Ok(false) => "normal".into(),
            Ok(true) => "left SCHED_FIFO".into(),
            Err(e) => format!("stayed real time: {e}"),
        };
        let mut last_flush = Instant::now();
        let mut run = BTreeMap::new();
        let mut msgs: Vec<(usize, Vec<u8>)> = Vec::with_capacity(CHANNELS.len());
        loop {
            let wait = self.flush_interval.saturating_sub(last_flush.elapsed());
            match self.rx.recv_timeout(wait) {
                Ok(Msg::Tick(t)) => {
                    self.write_tick(&t, &mut msgs);
                    self.counters.queued.fetch_sub(1, Ordering::Relaxed);
                }
                Ok(Msg::Event(e)) => {
                    self.write_event(&e);
                    self.counters.queued.fetch_sub(1, Ordering::Relaxed);
                }
                Ok(Msg::Close(r)) => {
                    run = r;
                    break;
                }
                Err(RecvTimeoutError::Disconnected) => break,
                Err(RecvTimeoutError::Timeout) => {}
            }
            if last_flush.elapsed() >= self.flush_interval
                || self.chunk_bytes >= self.chunk_size_bytes
            {
                self.flush();
                last_flush = Instant::now();
            }
        }
        // Whatever was queued before Close goes in too.
        while let Ok(m) = self.rx.try_recv() {
            match m {
                Msg::Tick(t) => self.write_tick(&t, &mut msgs),
                Msg::Event(e) => self.write_event(&e),
                Msg::Close(_) => {}
            }
        }
        self.finish(run)
    }

    fn write_tick(&mut self, t: &Tick, msgs: &mut Vec<(usize, Vec<u8>)>) {
        msgs.clear();
        let dropped = self.counters.ticks_dropped.load(Ordering::Relaxed);
        if channels::encode_tick(t, self.clock, dropped, msgs).is_err() {
            self.summary.encode_errors += 1;
            return;
        }
        let log_time = self.clock.unix_ns(t.stamp);
        let ts = scene::timestamp(log_time);
        match scene::encode(&scene::transforms(t, self.scene.spec(), ts)) {
            Ok(b) => msgs.push((TF, b)),
            Err(_) => self.summary.encode_errors += 1,
        }
        if let Some(update) = self.scene.observe(t, ts) {
            match scene::encode(&update) {
                Ok(b) => msgs.push((SCENE, b)),
                Err(_) => self.summary.encode_errors += 1,
            }
        }
        for (ch, bytes) in msgs.drain(..) {
            self.log(ch, bytes, log_time);
        }
        self.summary.ticks_written += 1;
    }

    /// Write one message to the file, then hand it to the live server (if serving).
    fn log(&mut self, ch: usize, bytes: Vec<u8>, log_time: u64) {
        let Some(c) = self.channels.get(ch) else {
            return;
        };
        c.log_with_meta(
            &bytes,
            PartialMetadata {
                log_time: Some(log_time),
            },
        );
        self.summary.messages_written += 1;
        self.chunk_bytes += bytes.len() as u64;
        if let Some(live) = &self.live {
            live.forward(ch, bytes, log_time);
        }
    }

    fn write_event(&mut self, e: &Event) {
        let Ok(bytes) = channels::encode_event(e, self.clock) else {
            self.summary.encode_errors += 1;
            return;
        };
        self.log(EVENTS, bytes, self.clock.unix_ns(e.stamp));
        self.summary.events_written += 1;
    }

    fn flush(&mut self) {
        self.chunk_bytes = 0;
        if let Some(h) = &self.handle {
            self.summary.flushes += 1;
            if h.flush().is_err() {
                self.summary.flush_errors += 1;
                self.counters.writer_failed.store(true, Ordering::Relaxed);
            }
        }
    }

    fn finish(mut self, run: BTreeMap<String, String>) -> LogSummary {
        self.summary.ticks_dropped = self.counters.ticks_dropped.load(Ordering::Relaxed);
        self.summary.events_dropped = self.counters.events_dropped.load(Ordering::Relaxed);
        let s = &self.summary;
        let mut end: BTreeMap<String, String> = [
            ("ticks_written", s.ticks_written),
            ("ticks_dropped", s.ticks_dropped),
            ("events_written", s.events_written),
            ("events_dropped", s.events_dropped),
            ("messages_written", s.messages_written),
            ("encode_errors", s.encode_errors),
            ("flush_errors", s.flush_errors),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect();
        end.insert("writer_scheduling".into(), s.writer_scheduling.clone());
        if let Some(live) = self.live.take() {
            let l = live.finish();
            end.insert("live_addr".into(), l.addr.to_string());
            end.insert("live_published".into(), l.published.to_string());
            end.insert("live_dropped".into(), l.dropped.to_string());
            end.insert("live_clients_peak".into(), l.clients_peak.to_string());
            self.summary.live = Some(l);
        }
        for (k, v) in run {
            end.entry(k).or_insert(v);
        }
        if let Some(h) = self.handle.take() {
            let ok = h.write_metadata(META_END, end).is_ok();
            match h.close() {
                Ok(mut w) => {
                    let flushed = w.flush().is_ok();
                    self.summary.bytes = w.get_ref().bytes;
                    if !(ok && flushed) {
                        self.summary.flush_errors += 1;
                    }
                }
                Err(_) => self.summary.flush_errors += 1,
            }
        }
        self.summary
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_formatting_matches_known_dates() {
        assert_eq!(utc_iso8601(0), "1970-01-01T00:00:00.000Z");
        // 2024-02-29T12:34:56.789Z: a leap day.
        let ns = 1_709_210_096_789_000_000;
        assert_eq!(utc_iso8601(ns), "2024-02-29T12:34:56.789Z");
        assert_eq!(
            default_file_name("paper lemniscate/1", ns),
            "20240229T123456Z-paper_lemniscate_1.mcap"
        );
        assert_eq!(default_file_name("", 0), "19700101T000000Z-flight.mcap");
    }

    #[test]
    fn epoch_maps_stamps_onto_utc() {
        let e = ClockEpoch {
            stamp: Stamp { ns: 5_000 },
            unix_ns: 1_000_000,
        };
        assert_eq!(e.map().unix_ns(Stamp { ns: 6_000 }), 1_001_000);
        assert_eq!(e.map().unix_ns(Stamp { ns: 0 }), 995_000);
    }
}

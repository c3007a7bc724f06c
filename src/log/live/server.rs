//! The server itself (feature `live`): see the parent module for the design.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use foxglove::websocket::{Client, ServerListener};
use foxglove::{
    ChannelBuilder, Context, PartialMetadata, RawChannel, WebSocketServer, WebSocketServerHandle,
};

use super::{LiveChannel, LiveError, LiveOptions, LiveSummary};

#[derive(Default)]
struct Counters {
    published: AtomicU64,
    dropped: AtomicU64,
    clients: AtomicU64,
    clients_peak: AtomicU64,
    subscriptions: AtomicU64,
    /// 0: not asked to wait; 1: waited, no client; 2: a client subscribed.
    waited: AtomicU8,
}

struct Listener(Arc<Counters>);

impl ServerListener for Listener {
    fn on_subscribe(&self, _client: Client, _channel: foxglove::websocket::ChannelView) {
        self.0.subscriptions.fetch_add(1, Ordering::Relaxed);
    }
    fn on_client_connect(&self) {
        let n = self.0.clients.fetch_add(1, Ordering::Relaxed) + 1;
        self.0.clients_peak.fetch_max(n, Ordering::Relaxed);
    }
    fn on_client_disconnect(&self) {
        let _ = self
            .0
            .clients
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1));
    }
}

/// How long the server stays up after the last message, with clients connected.
const LINGER: Duration = Duration::from_millis(300);

struct Forward {
    channel: usize,
    bytes: Vec<u8>,
    log_time: u64,
}

/// The running server, owned by the log writer.
pub struct Live {
    tx: Option<SyncSender<Forward>>,
    counters: Arc<Counters>,
    thread: Option<JoinHandle<()>>,
    server: Option<WebSocketServerHandle>,
    runtime: Option<tokio::runtime::Runtime>,
    addr: SocketAddr,
}

/// Waits for a client of a running [`Live`] (see [`LiveWatch::wait_for_client`]).
pub struct LiveWatch(Arc<Counters>);

impl LiveWatch {
    /// Block up to `limit` until a client has subscribed to something, then half a second
    /// more for the rest of its subscriptions (Foxglove subscribes per panel topic). Returns
    /// whether one did; the summary reports it.
    pub fn wait_for_client(&self, limit: Duration) -> bool {
        let t0 = Instant::now();
        let mut ok = true;
        while self.0.subscriptions.load(Ordering::Relaxed) == 0 {
            if t0.elapsed() >= limit {
                ok = false;
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        if ok {
            std::thread::sleep(Duration::from_millis(500));
        }
        self.0.waited.store(1 + u8::from(ok), Ordering::Relaxed);
        ok
    }
}

impl Live {
    /// Start serving `channels` (indexed as the writer indexes them) on `opts.addr`, and
    /// wait for a client if asked to.
    pub fn start(opts: &LiveOptions, channels: &[LiveChannel]) -> Result<Self, LiveError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("osprey-live-io")
            .on_thread_start(|| {
                let _ = crate::runtime::sched::leave_realtime();
            })
            .enable_all()
            .build()
            .map_err(LiveError::Runtime)?;
        let ctx = Context::new();
        let mut raw: Vec<Arc<RawChannel>> = Vec::with_capacity(channels.len());
        for c in channels {
            let ch = ChannelBuilder::new(&c.topic)
                .context(&ctx)
                .message_encoding(&c.message_encoding)
                .schema(c.schema.clone())
                .build_raw()
                .map_err(|source| LiveError::Channel {
                    topic: c.topic.clone(),
                    source,
                })?;
            raw.push(ch);
        }
        let counters = Arc::new(Counters::default());
        let server = WebSocketServer::new()
            .name(format!("osprey {}", crate::VERSION))
            .bind(opts.addr.ip().to_string(), opts.addr.port())
            .context(&ctx)
            .message_backlog_size(opts.client_backlog.max(1))
            .listener(Arc::new(Listener(counters.clone())))
            .tokio_runtime(runtime.handle());
        let server = runtime
            .block_on(server.start())
            .map_err(|source| LiveError::Bind {
                addr: opts.addr,
                source,
            })?;
        let addr = SocketAddr::new(opts.addr.ip(), server.port());
        let (tx, rx) = sync_channel(opts.queue_len.max(1));
        let c = counters.clone();
        let thread = std::thread::Builder::new()
            .name("osprey-live".into())
            .spawn(move || publish(rx, raw, ctx, c))
            .map_err(LiveError::Spawn)?;
        Ok(Self {
            tx: Some(tx),
            counters,
            thread: Some(thread),
            server: Some(server),
            runtime: Some(runtime),
            addr,
        })
    }

    /// A handle that waits for a client while the server runs on another thread.
    pub fn watch(&self) -> LiveWatch {
        LiveWatch(self.counters.clone())
    }

    /// The address clients connect to.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Hand one message to the server; never waits. A full queue drops it and counts it.
    pub fn forward(&self, channel: usize, bytes: Vec<u8>, log_time: u64) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(Forward {
            channel,
            bytes,
            log_time,
        }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Publish what is queued, stop the server and report.
    pub fn finish(mut self) -> LiveSummary {
        self.stop();
        self.summary()
    }

    fn summary(&self) -> LiveSummary {
        let c = &self.counters;
        LiveSummary {
            addr: self.addr,
            published: c.published.load(Ordering::Relaxed),
            dropped: c.dropped.load(Ordering::Relaxed),
            clients_peak: c.clients_peak.load(Ordering::Relaxed),
            subscriptions: c.subscriptions.load(Ordering::Relaxed),
            waited_for_client: match c.waited.load(Ordering::Relaxed) {
                0 => None,
                1 => Some(false),
                _ => Some(true),
            },
        }
    }

    fn stop(&mut self) {
        // Closing the queue ends the live thread once it has published what is in it.
        self.tx.take();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
            // Stopping the server drops what the clients' outboxes still hold: give the I/O
            // thread a moment to send the flight's last messages to whoever is watching.
            if self.counters.clients.load(Ordering::Relaxed) > 0 {
                std::thread::sleep(LINGER);
            }
        }
        if let Some(server) = self.server.take() {
            // The shutdown handle is async; the clients are told the server is going away.
            let shutdown = server.stop();
            if let Some(rt) = &self.runtime {
                let _ = rt.block_on(async {
                    tokio::time::timeout(Duration::from_secs(2), shutdown.wait()).await
                });
            }
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(Duration::from_secs(1));
        }
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        self.stop();
    }
}

fn publish(
    rx: Receiver<Forward>,
    channels: Vec<Arc<RawChannel>>,
    // Channels hold only a weak reference to their context: keep it alive here.
    _ctx: Arc<Context>,
    counters: Arc<Counters>,
) {
    let _ = crate::runtime::sched::leave_realtime();
    while let Ok(f) = rx.recv() {
        if let Some(c) = channels.get(f.channel) {
            c.log_with_meta(
                &f.bytes,
                PartialMetadata {
                    log_time: Some(f.log_time),
                },
            );
            counters.published.fetch_add(1, Ordering::Relaxed);
        }
    }
}

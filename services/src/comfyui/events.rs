//! ComfyUI's `/ws?clientId=` event stream: a queued run followed as it happens (sampler
//! steps to the terminal, its end, its execution error) instead of by polling. A server
//! without the route, or a stream that breaks, leaves the run to the history's polling.

use super::{SERVICE, workflow_error};
use crate::ServiceError;
use serde_json::Value;
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tungstenite::protocol::WebSocketConfig;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// Frames above this are refused (live previews are a few hundred kB; events are small).
const MAX_FRAME: usize = 16 << 20;

/// How long one read waits before the run's deadline is looked at again.
const READ_SLICE: Duration = Duration::from_millis(250);

/// How a followed run ended, when it did not fail.
#[derive(Debug, PartialEq)]
pub(super) enum End {
    /// It finished: its outputs are in the history.
    Done,
    /// The stream ended or broke first (why): the history is polled instead.
    Lost(String),
}

/// An open event stream of one client id.
pub(super) struct Events {
    socket: WebSocket<MaybeTlsStream<TcpStream>>,
    /// The same socket, to change its read timeout under the TLS layer.
    tcp: TcpStream,
}

/// `ws://` or `wss://` for the server's `http://` or `https://` base.
fn ws_url(base: &str, client_id: &str) -> Result<reqwest::Url, String> {
    let mut url = reqwest::Url::parse(&format!("{base}/ws"))
        .map_err(|e| format!("`{base}` is not a URL: {e}"))?;
    let scheme = match url.scheme() {
        "http" => "ws",
        "https" => "wss",
        other => return Err(format!("cannot follow a `{other}` server over /ws")),
    };
    url.set_scheme(scheme)
        .map_err(|()| format!("cannot make a {scheme} URL of `{base}`"))?;
    url.query_pairs_mut().append_pair("clientId", client_id);
    Ok(url)
}

impl Events {
    /// Opens the stream; why not, when the server has no `/ws` or cannot be reached.
    pub(super) fn open(base: &str, client_id: &str, timeout: Duration) -> Result<Events, String> {
        let url = ws_url(base, client_id)?;
        let addrs = url
            .socket_addrs(|| None)
            .map_err(|e| format!("cannot resolve {}: {e}", url.host_str().unwrap_or("?")))?;
        let tcp = addrs
            .iter()
            .find_map(|a| TcpStream::connect_timeout(a, timeout).ok())
            .ok_or_else(|| format!("cannot connect to {url}"))?;
        let set = |t| {
            tcp.set_read_timeout(Some(t))
                .and_then(|()| tcp.set_write_timeout(Some(t)))
                .map_err(|e| format!("cannot set the socket's timeouts: {e}"))
        };
        set(timeout)?;
        let config = WebSocketConfig::default()
            .max_message_size(Some(MAX_FRAME))
            .max_frame_size(Some(MAX_FRAME));
        let clone = tcp
            .try_clone()
            .map_err(|e| format!("cannot share the socket: {e}"))?;
        let (socket, _) =
            tungstenite::client_tls_with_config(url.as_str(), clone, Some(config), None).map_err(
                |e| match e {
                    tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r)) => {
                        format!("it answered {} to /ws", r.status())
                    }
                    other => format!("the /ws handshake failed: {other}"),
                },
            )?;
        set(READ_SLICE)?;
        let mut events = Events { socket, tcp };
        events.greeted(Instant::now() + timeout)?;
        Ok(events)
    }

    /// Waits for the server's first `status`: it is sent once the client id is registered,
    /// and a prompt queued before that would run unannounced.
    fn greeted(&mut self, deadline: Instant) -> Result<(), String> {
        while Instant::now() < deadline {
            match self.socket.read() {
                Ok(Message::Text(t)) => {
                    let v: Value = serde_json::from_str(&t)
                        .map_err(|_| "/ws sent a frame that is not JSON".to_owned())?;
                    if v["type"] == "status" {
                        return Ok(());
                    }
                }
                Ok(_) => {}
                Err(tungstenite::Error::Io(e)) if timed_out(&e) => {}
                Err(e) => return Err(format!("/ws broke: {e}")),
            }
        }
        Err("/ws sent no status".into())
    }

    /// Reads events until prompt `id` ends (by `deadline`), telling `progress` its steps.
    pub(super) fn follow(
        &mut self,
        id: &str,
        deadline: Instant,
        progress: &dyn Fn(&str),
    ) -> Result<End, ServiceError> {
        let mut shown = None;
        loop {
            if Instant::now() > deadline {
                return Ok(End::Lost("the run's time is up".into()));
            }
            let text = match self.socket.read() {
                Ok(Message::Text(t)) => t,
                Ok(Message::Close(_)) => return Ok(End::Lost("the server closed /ws".into())),
                // Previews and pings (answered by the library on the next read).
                Ok(_) => continue,
                Err(tungstenite::Error::Io(e)) if timed_out(&e) => continue,
                Err(e) => return Ok(End::Lost(format!("/ws broke: {e}"))),
            };
            let Ok(event) = serde_json::from_str::<Value>(&text) else {
                return Ok(End::Lost("/ws sent a frame that is not JSON".into()));
            };
            let data = &event["data"];
            if data["prompt_id"].as_str() != Some(id) {
                continue;
            }
            match event["type"].as_str().unwrap_or("") {
                "progress" => {
                    let (value, max) = (data["value"].as_u64(), data["max"].as_u64());
                    // A line at each quarter of the steps, not at every step.
                    if let (Some(v), Some(m)) = (value, max.filter(|&m| m > 0)) {
                        let quarter = v.min(m) * 4 / m;
                        if shown != Some(quarter) {
                            shown = Some(quarter);
                            progress(&format!("{SERVICE}: {id}: step {v} of {m}"));
                        }
                    }
                }
                "executing" if data["node"].is_null() => return Ok(End::Done),
                "execution_success" => return Ok(End::Done),
                "execution_error" => return Err(workflow_error(data)),
                "execution_interrupted" => {
                    return Err(ServiceError::Workflow {
                        service: SERVICE,
                        node: data["node_id"].as_str().unwrap_or("?").to_owned(),
                        class: data["node_type"].as_str().unwrap_or("?").to_owned(),
                        message: "the run was interrupted on the server".into(),
                    });
                }
                _ => {}
            }
        }
    }
}

/// A read that found nothing within its slice of time.
fn timed_out(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
    )
}

impl Drop for Events {
    fn drop(&mut self) {
        // A polite close; the socket goes either way.
        let _ = self.tcp.set_write_timeout(Some(READ_SLICE));
        let _ = self.socket.close(None);
        let _ = self.socket.flush();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stream_url_follows_the_servers_scheme() {
        assert_eq!(
            ws_url("http://gpu-box:8188", "c1").unwrap().as_str(),
            "ws://gpu-box:8188/ws?clientId=c1"
        );
        assert_eq!(
            ws_url("https://comfy.lab/api", "a b").unwrap().as_str(),
            "wss://comfy.lab/api/ws?clientId=a+b"
        );
        assert!(ws_url("ftp://x", "c").is_err());
    }
}

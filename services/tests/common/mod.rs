//! Local fakes of the services, on 127.0.0.1 and a free port: strict about what the real
//! APIs accept (as documented), answering with images, and with faults injected on demand.

#![allow(dead_code)]

use image::{GrayImage, Luma, Rgb, RgbImage};
use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

pub const KEY: &str = "sk-test-5f1e0c9a7b3d";

/// A fault a fake gives instead of an answer, once per entry.
#[derive(Clone, Debug)]
pub enum Fault {
    /// Status, headers and body.
    Status(u16, Vec<(&'static str, String)>, String),
    /// The connection closed without an answer.
    Reset,
    /// The answer comes after this long.
    Delay(Duration),
    /// A 200 whose body is not JSON.
    Garbage,
    /// Images of another size than asked.
    WrongSize,
}

/// What a fake saw.
#[derive(Default)]
pub struct Seen {
    pub requests: usize,
    /// Images asked for by requests it answered or faulted.
    pub images: usize,
    pub times: Vec<Instant>,
    pub rejections: Vec<String>,
}

pub struct Fake {
    pub url: String,
    pub seen: Arc<Mutex<Seen>>,
    pub faults: Arc<Mutex<VecDeque<Fault>>>,
    /// Every answer waits this long (a generator takes time).
    pub latency: Arc<Mutex<Duration>>,
    stop: Arc<AtomicBool>,
}

impl Drop for Fake {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        // Wake the accepting thread so that it sees the flag and ends.
        let _ = TcpStream::connect(self.url.trim_start_matches("http://"));
    }
}

/// A parsed request: what a handler checks.
pub struct Request {
    pub method: String,
    pub path: String,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Request {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }
}

/// A handler's answer: status and body (a PNG or JSON), or a refusal's status and reason.
pub type Answer = Result<(u16, Vec<u8>), (u16, String)>;

type Handler = dyn Fn(&Request, bool) -> Answer + Send + Sync;

/// What takes over a connection that asks to become a WebSocket.
pub type Upgrade = dyn Fn(&Request, TcpStream) + Send + Sync;

/// Starts a fake whose `handle` checks each request and answers; `images_of` says how many
/// images a request asks for (counted before any fault).
pub fn start(
    handle: impl Fn(&Request, bool) -> Answer + Send + Sync + 'static,
    images_of: impl Fn(&Request) -> usize + Send + Sync + 'static,
) -> Fake {
    start_with(handle, images_of, None)
}

/// [`start`], with `upgrade` taking WebSocket requests (without it they go to `handle`).
pub fn start_with(
    handle: impl Fn(&Request, bool) -> Answer + Send + Sync + 'static,
    images_of: impl Fn(&Request) -> usize + Send + Sync + 'static,
    upgrade: Option<Arc<Upgrade>>,
) -> Fake {
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind a fake");
    let url = format!("http://{}", listener.local_addr().unwrap());
    let seen = Arc::new(Mutex::new(Seen::default()));
    let faults = Arc::new(Mutex::new(VecDeque::new()));
    let latency = Arc::new(Mutex::new(Duration::ZERO));
    let stop = Arc::new(AtomicBool::new(false));
    let handle: Arc<Handler> = Arc::new(handle);
    let images_of: Arc<dyn Fn(&Request) -> usize + Send + Sync> = Arc::new(images_of);
    {
        let (seen, faults, latency, stop) =
            (seen.clone(), faults.clone(), latency.clone(), stop.clone());
        std::thread::spawn(move || {
            for stream in listener.incoming() {
                if stop.load(Ordering::SeqCst) {
                    return;
                }
                let Ok(stream) = stream else { continue };
                let (seen, faults, latency, handle, images_of, upgrade) = (
                    seen.clone(),
                    faults.clone(),
                    latency.clone(),
                    handle.clone(),
                    images_of.clone(),
                    upgrade.clone(),
                );
                // Each connection on its own thread: requests in flight together are
                // served together, as a real service does.
                std::thread::spawn(move || {
                    let Ok(req) = read_request(&stream) else {
                        return;
                    };
                    let websocket = req
                        .header("upgrade")
                        .is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
                    if let Some(up) = upgrade.filter(|_| websocket) {
                        return up(&req, stream);
                    }
                    // Faults are for the service's API calls, not an attempt at a stream.
                    let fault = if websocket {
                        None
                    } else {
                        faults.lock().unwrap().pop_front()
                    };
                    {
                        let mut s = seen.lock().unwrap();
                        s.requests += 1;
                        s.images += images_of(&req);
                        s.times.push(Instant::now());
                    }
                    // Copied out first: a guard held through the sleep would serialise requests.
                    let wait = *latency.lock().unwrap();
                    std::thread::sleep(wait);
                    respond(stream, &req, fault, &*handle, &seen);
                });
            }
        });
    }
    Fake {
        url,
        seen,
        faults,
        latency,
        stop,
    }
}

/// Reads one HTTP/1.1 request: its head, and a body of `Content-Length` or chunked.
fn read_request(stream: &TcpStream) -> Result<Request, String> {
    let mut r = BufReader::new(stream);
    let mut line = String::new();
    r.read_line(&mut line).map_err(|e| e.to_string())?;
    let mut words = line.split_whitespace();
    let (method, path) = (
        words.next().ok_or("empty")?.to_owned(),
        words.next().ok_or("no path")?.to_owned(),
    );
    let mut headers = Vec::new();
    loop {
        let mut h = String::new();
        r.read_line(&mut h).map_err(|e| e.to_string())?;
        let h = h.trim_end();
        if h.is_empty() {
            break;
        }
        let (k, v) = h.split_once(':').ok_or("a malformed header")?;
        headers.push((k.trim().to_owned(), v.trim().to_owned()));
    }
    let req = Request {
        method,
        path,
        headers,
        body: Vec::new(),
    };
    let mut body = Vec::new();
    if let Some(n) = req.header("content-length") {
        let n: usize = n.parse().map_err(|_| "a bad Content-Length")?;
        body.resize(n, 0);
        r.read_exact(&mut body).map_err(|e| e.to_string())?;
    } else if req
        .header("transfer-encoding")
        .is_some_and(|t| t.eq_ignore_ascii_case("chunked"))
    {
        loop {
            let mut size = String::new();
            r.read_line(&mut size).map_err(|e| e.to_string())?;
            let n = usize::from_str_radix(size.trim(), 16).map_err(|_| "a bad chunk size")?;
            let mut chunk = vec![0; n + 2];
            r.read_exact(&mut chunk).map_err(|e| e.to_string())?;
            if n == 0 {
                break;
            }
            body.extend_from_slice(&chunk[..n]);
        }
    }
    Ok(Request { body, ..req })
}

fn write(mut stream: TcpStream, status: u16, body: &[u8], extra: &[(&str, String)]) {
    let kind = if body.starts_with(b"\x89PNG") {
        "image/png"
    } else {
        "application/json"
    };
    let mut head = format!(
        "HTTP/1.1 {status} {}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n",
        reason(status),
        body.len()
    );
    for (k, v) in extra {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str("\r\n");
    let _ = stream.write_all(head.as_bytes());
    let _ = stream.write_all(body);
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        401 => "Unauthorized",
        404 => "Not Found",
        429 => "Too Many Requests",
        500 => "Internal Server Error",
        502 => "Bad Gateway",
        503 => "Service Unavailable",
        _ => "Status",
    }
}

fn respond(
    stream: TcpStream,
    req: &Request,
    fault: Option<Fault>,
    handle: &Handler,
    seen: &Mutex<Seen>,
) {
    let wrong_size = matches!(fault, Some(Fault::WrongSize));
    match fault {
        Some(Fault::Status(code, headers, body)) => write(stream, code, body.as_bytes(), &headers),
        // Closed unanswered: the client sees the connection end.
        Some(Fault::Reset) => drop(stream),
        Some(Fault::Delay(d)) => {
            std::thread::sleep(d);
            answer(stream, req, handle, false, seen);
        }
        Some(Fault::Garbage) => write(stream, 200, b"{\"data\": [{\"b64_json\": ", &[]),
        Some(Fault::WrongSize) | None => answer(stream, req, handle, wrong_size, seen),
    }
}

fn answer(
    stream: TcpStream,
    req: &Request,
    handle: &Handler,
    wrong_size: bool,
    seen: &Mutex<Seen>,
) {
    match handle(req, wrong_size) {
        Ok((status, body)) => write(stream, status, &body, &[]),
        Err((status, why)) => {
            seen.lock().unwrap().rejections.push(why.clone());
            let body = serde_json::json!({"error": {"message": why, "type": "invalid_request_error", "param": null, "code": null}});
            write(stream, status, body.to_string().as_bytes(), &[]);
        }
    }
}

const MODELS: [&str; 4] = [
    "gpt-image-1",
    "gpt-image-1-mini",
    "gpt-image-1.5",
    "gpt-image-2",
];

/// What a fake generator paints on the canvas it was sent, given which pixels are editable.
pub type Paint<'a> = &'a (dyn Fn(&RgbImage, &dyn Fn(u32, u32) -> bool) -> RgbImage + Sync);

/// `POST /v1/images/edits`, checked as the API does; answers `n` painted images of the
/// asked size (of another size when `wrong_size`).
pub fn openai_edits(req: &Request, wrong_size: bool, paint: Paint) -> Answer {
    let bad = |why: &str| Err((400, why.to_owned()));
    if req.method != "POST" || req.path != "/v1/images/edits" {
        return Err((404, format!("no route {} {}", req.method, req.path)));
    }
    if req.header("authorization") != Some(&format!("Bearer {KEY}")) {
        return Err((401, "Incorrect API key provided".into()));
    }
    let parts =
        multipart(req.header("content-type").unwrap_or(""), &req.body).map_err(|e| (400, e))?;
    let text = |name: &str| {
        parts
            .iter()
            .find(|p| p.name == name)
            .map(|p| String::from_utf8_lossy(&p.data).into_owned())
    };
    let file = |name: &str| {
        parts
            .iter()
            .find(|p| p.name == name && p.filename.is_some())
    };
    let Some(image) = file("image") else {
        return bad("image is required");
    };
    let Ok(image) = image::load_from_memory(&image.data) else {
        return bad("image is not a PNG");
    };
    let Some(mask) = file("mask") else {
        return bad("this fake wants a mask");
    };
    if mask.content_type.as_deref() != Some("image/png") {
        return bad("mask must be image/png");
    }
    let Ok(mask) = image::load_from_memory(&mask.data) else {
        return bad("mask is not a PNG");
    };
    if !mask.color().has_alpha() || mask.width() != image.width() || mask.height() != image.height()
    {
        return bad("mask must be an RGBA PNG of the image's size");
    }
    let mask = mask.to_rgba8();
    let prompt = text("prompt").unwrap_or_default();
    if prompt.is_empty() || prompt.len() > 32000 {
        return bad("prompt is required (at most 32000 characters)");
    }
    let model = text("model").unwrap_or_else(|| "gpt-image-1.5".into());
    if !MODELS.contains(&model.as_str()) {
        return bad("unknown model");
    }
    let n: usize = match text("n").map(|n| n.parse()) {
        None => 1,
        Some(Ok(n)) if (1..=10).contains(&n) => n,
        _ => return bad("n is between 1 and 10"),
    };
    let size = text("size").unwrap_or_default();
    if !["1024x1024", "1536x1024", "1024x1536"].contains(&size.as_str())
        || size != format!("{}x{}", image.width(), image.height())
    {
        return bad("size must be an accepted one, and the image's");
    }
    if let Some(q) = text("quality")
        && !["low", "medium", "high", "auto"].contains(&q.as_str())
    {
        return bad("bad quality");
    }
    if let Some(f) = text("input_fidelity")
        && (!["high", "low"].contains(&f.as_str()) || model == "gpt-image-1-mini")
    {
        return bad("bad input_fidelity");
    }
    if !mask.pixels().any(|p| p.0[3] == 0) {
        return bad("the mask leaves nothing to edit");
    }
    let canvas = image.to_rgb8();
    let mut painted = paint(&canvas, &|u, v| mask.get_pixel(u, v).0[3] == 0);
    if wrong_size {
        painted = image::imageops::resize(&painted, 512, 512, image::imageops::FilterType::Nearest);
    }
    let data: Vec<_> = (0..n)
        .map(|_| serde_json::json!({ "b64_json": dallebot_services::base64(&png(&painted)) }))
        .collect();
    let body = serde_json::json!({ "created": 1_700_000_000, "data": data, "size": size });
    Ok((200, body.to_string().into_bytes()))
}

/// `POST /sdapi/v1/img2img`, checked as the API does (basic auth `auth`).
pub fn sdapi_img2img(req: &Request, wrong_size: bool, auth: &str, paint: Paint) -> Answer {
    let bad = |status: u16, why: &str| Err((status, why.to_owned()));
    if req.method != "POST" || req.path != "/sdapi/v1/img2img" {
        return bad(404, "Not Found");
    }
    if req.header("authorization")
        != Some(&format!(
            "Basic {}",
            dallebot_services::base64(auth.as_bytes())
        ))
    {
        return bad(401, "Incorrect username or password");
    }
    let Ok(body) = serde_json::from_slice::<serde_json::Value>(&req.body) else {
        return bad(422, "body is not JSON");
    };
    let decode = |v: &serde_json::Value| dallebot_services::decode_image("fake", v.as_str()?).ok();
    let Some(init) = body["init_images"].get(0).and_then(decode) else {
        return bad(404, "Init image not found");
    };
    let Some(mask) = decode(&body["mask"]) else {
        return bad(500, "Invalid encoded image");
    };
    let (w, h) = (body["width"].as_u64(), body["height"].as_u64());
    if (w, h) != (Some(init.width() as u64), Some(init.height() as u64))
        || mask.width() != init.width()
    {
        return bad(
            422,
            "width and height must be the init image's and the mask's",
        );
    }
    let n = body["batch_size"].as_u64().unwrap_or(1) as usize;
    let d = body["denoising_strength"].as_f64().unwrap_or(0.75);
    if !(1..=8).contains(&n)
        || !(0.0..=1.0).contains(&d)
        || body["prompt"].as_str().is_none_or(str::is_empty)
    {
        return bad(422, "batch_size, denoising_strength or prompt out of range");
    }
    let mask = image::DynamicImage::ImageRgb8(mask).to_luma8();
    let mut painted = paint(&init, &|u, v| mask.get_pixel(u, v).0[0] > 127);
    if wrong_size {
        painted = image::imageops::resize(&painted, 64, 64, image::imageops::FilterType::Nearest);
    }
    let images: Vec<String> = (0..n)
        .map(|_| dallebot_services::base64(&png(&painted)))
        .collect();
    let answer = serde_json::json!({ "images": images, "parameters": {}, "info": "{}" });
    Ok((200, answer.to_string().into_bytes()))
}

/// A ComfyUI server's state: uploaded inputs, finished prompts' outputs, polls so far.
#[derive(Default)]
pub struct Comfy {
    pub inputs: std::collections::HashMap<String, Vec<u8>>,
    pub outputs: std::collections::HashMap<String, Vec<u8>>,
    /// Prompt id -> (saved file names, history polls so far).
    pub prompts: std::collections::HashMap<String, (Vec<String>, usize)>,
    /// The next prompt fails while executing, at this node.
    pub fail_at: Option<(String, String, String)>,
    pub failed: std::collections::HashSet<String>,
    /// Open `/ws` streams by client id.
    pub sockets: std::collections::HashMap<String, std::sync::mpsc::Sender<Option<String>>>,
    /// The streams end right after a run starts, without a closing handshake.
    pub drop_streams: bool,
    /// History requests, per prompt id.
    pub history_asked: std::collections::HashMap<String, usize>,
}

impl Comfy {
    /// Whether the history was asked about every prompt a number of times that `ok` takes.
    pub fn history_asked_each(&self, ok: impl Fn(usize) -> bool) -> bool {
        self.history_asked.values().all(|&n| ok(n))
    }
}

/// `GET /ws?clientId=`: checks the handshake as ComfyUI's aiohttp server does, answers 101,
/// sends the initial `status`, then the events that `/prompt` queues for this client.
pub fn comfyui_events(req: &Request, mut stream: TcpStream, state: &Mutex<Comfy>) {
    let refuse = |mut s: TcpStream, why: &str| {
        let body = why.as_bytes();
        let _ = write!(
            s,
            "HTTP/1.1 400 Bad Request\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
            body.len()
        );
        let _ = s.write_all(body);
    };
    let (path, query) = req.path.split_once('?').unwrap_or((&req.path, ""));
    let client = query
        .split('&')
        .find_map(|kv| kv.strip_prefix("clientId="))
        .unwrap_or("");
    let key = req.header("sec-websocket-key").unwrap_or("");
    if req.method != "GET" || path.trim_start_matches("/api") != "/ws" {
        return refuse(stream, "not the /ws route");
    }
    if req.header("sec-websocket-version") != Some("13")
        || key.is_empty()
        || !req
            .header("connection")
            .is_some_and(|c| c.to_ascii_lowercase().contains("upgrade"))
    {
        return refuse(stream, "not a WebSocket handshake");
    }
    if client.is_empty() {
        return refuse(stream, "no clientId");
    }
    let accept = tungstenite::handshake::derive_accept_key(key.as_bytes());
    let _ = write!(
        stream,
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: {accept}\r\n\r\n"
    );
    let (tx, rx) = std::sync::mpsc::channel();
    state.lock().unwrap().sockets.insert(client.to_owned(), tx);
    let mut ws =
        tungstenite::WebSocket::from_raw_socket(stream, tungstenite::protocol::Role::Server, None);
    let status = serde_json::json!({"type": "status", "data": {"status": {"exec_info": {"queue_remaining": 0}}, "sid": client}});
    if ws
        .send(tungstenite::Message::text(status.to_string()))
        .is_err()
    {
        return;
    }
    // `None` ends the stream abruptly; the sender's end (the test's end) closes it.
    while let Ok(Some(event)) = rx.recv() {
        if ws.send(tungstenite::Message::text(event)).is_err() {
            return;
        }
    }
}

/// The events of a run as ComfyUI sends them to its client: start, the nodes, the
/// sampler's steps with a binary preview, and the end (or the execution error).
fn run_events(st: &Comfy, client: &str, id: &str, steps: u64, failed: bool) -> bool {
    let Some(tx) = st.sockets.get(client) else {
        return false;
    };
    let ev = |kind: &str, data: serde_json::Value| {
        let _ = tx.send(Some(
            serde_json::json!({"type": kind, "data": data}).to_string(),
        ));
    };
    ev(
        "execution_start",
        serde_json::json!({"prompt_id": id, "timestamp": 0}),
    );
    if st.drop_streams {
        let _ = tx.send(None);
        return false;
    }
    ev(
        "execution_cached",
        serde_json::json!({"nodes": [], "prompt_id": id}),
    );
    ev(
        "executing",
        serde_json::json!({"node": "7", "display_node": "7", "prompt_id": id}),
    );
    for v in 1..=steps {
        ev(
            "progress",
            serde_json::json!({"value": v, "max": steps, "prompt_id": id, "node": "7"}),
        );
    }
    if failed {
        let (node, class, message) = st.fail_at.clone().unwrap();
        ev(
            "execution_error",
            serde_json::json!({"prompt_id": id, "node_id": node, "node_type": class, "exception_message": message, "exception_type": "RuntimeError", "traceback": []}),
        );
        return true;
    }
    ev(
        "executed",
        serde_json::json!({"node": "9", "display_node": "9", "output": {}, "prompt_id": id}),
    );
    ev(
        "executing",
        serde_json::json!({"node": null, "prompt_id": id}),
    );
    ev(
        "execution_success",
        serde_json::json!({"prompt_id": id, "timestamp": 0}),
    );
    true
}

const CLASSES: [(&str, &[&str]); 9] = [
    ("CheckpointLoaderSimple", &["ckpt_name"]),
    ("CLIPTextEncode", &["text", "clip"]),
    ("LoadImage", &["image"]),
    (
        "VAEEncodeForInpaint",
        &["pixels", "vae", "mask", "grow_mask_by"],
    ),
    ("RepeatLatentBatch", &["samples", "amount"]),
    (
        "KSampler",
        &[
            "model",
            "seed",
            "steps",
            "cfg",
            "sampler_name",
            "scheduler",
            "positive",
            "negative",
            "latent_image",
            "denoise",
        ],
    ),
    ("VAEDecode", &["samples", "vae"]),
    ("SaveImage", &["images", "filename_prefix"]),
    ("PreviewImage", &["images"]),
];

/// The checks of ComfyUI's `validate_prompt` that a workflow can fail here: `node_errors`.
fn validate(
    prompt: &serde_json::Value,
    state: &Comfy,
) -> serde_json::Map<String, serde_json::Value> {
    let mut errors = serde_json::Map::new();
    let Some(nodes) = prompt.as_object() else {
        return errors;
    };
    for (id, node) in nodes {
        let class = node["class_type"].as_str().unwrap_or("");
        let mut errs = Vec::new();
        let mut err = |kind: &str, message: &str, details: String| {
            errs.push(serde_json::json!({"type": kind, "message": message, "details": details, "extra_info": {}}));
        };
        match CLASSES.iter().find(|(c, _)| *c == class) {
            None => err(
                "invalid_prompt",
                "Cannot execute because node does not exist.",
                class.into(),
            ),
            Some((_, required)) => {
                for r in *required {
                    match &node["inputs"][*r] {
                        serde_json::Value::Null => err(
                            "required_input_missing",
                            "Required input is missing",
                            r.to_string(),
                        ),
                        serde_json::Value::Array(link)
                            if link.len() == 2
                                && nodes.get(link[0].as_str().unwrap_or("")).is_none() =>
                        {
                            err("bad_linked_input", "Bad linked input", r.to_string())
                        }
                        _ => {}
                    }
                }
            }
        }
        let text = |k: &str| node["inputs"][k].as_str().unwrap_or("").to_owned();
        if class == "CheckpointLoaderSimple"
            && ![
                "sd-v1-5-inpainting.safetensors",
                "sd15-inpainting.safetensors",
            ]
            .contains(&text("ckpt_name").as_str())
        {
            err(
                "value_not_in_list",
                "Value not in list",
                format!(
                    "ckpt_name: '{}' not in ['sd-v1-5-inpainting.safetensors', 'sd15-inpainting.safetensors']",
                    text("ckpt_name")
                ),
            );
        }
        if class == "KSampler"
            && !["euler", "euler_ancestral", "dpmpp_2m", "ddim"]
                .contains(&text("sampler_name").as_str())
        {
            err(
                "value_not_in_list",
                "Value not in list",
                format!("sampler_name: '{}' not in list", text("sampler_name")),
            );
        }
        if class == "LoadImage" && !state.inputs.contains_key(&text("image")) {
            err(
                "custom_validation_failed",
                "Custom validation failed for node",
                format!("image - Invalid image file: {}", text("image")),
            );
        }
        if !errs.is_empty() {
            errors.insert(
                id.clone(),
                serde_json::json!({"errors": errs, "dependent_outputs": [], "class_type": class}),
            );
        }
    }
    errors
}

/// A ComfyUI server (its documented routes; `/ws` is [`comfyui_events`]): runs a workflow by painting the
/// uploaded image where its alpha is 0, `amount` times, into the save node's outputs.
pub fn comfyui(req: &Request, wrong_size: bool, state: &Mutex<Comfy>, paint: Paint) -> Answer {
    let json = |v: serde_json::Value| Ok((200, v.to_string().into_bytes()));
    let mut st = state.lock().unwrap();
    let path = req
        .path
        .split('?')
        .next()
        .unwrap_or("")
        .trim_start_matches("/api");
    match (req.method.as_str(), path) {
        ("POST", "/upload/image") => {
            let parts = multipart(req.header("content-type").unwrap_or(""), &req.body)
                .map_err(|e| (400, e))?;
            let image = parts
                .iter()
                .find(|p| p.name == "image" && p.filename.is_some())
                .ok_or((400, String::new()))?;
            if image::load_from_memory(&image.data).is_err() {
                return Err((400, "not an image".into()));
            }
            let name = image.filename.clone().unwrap();
            st.inputs.insert(name.clone(), image.data.clone());
            json(serde_json::json!({"name": name, "subfolder": "", "type": "input"}))
        }
        ("POST", "/prompt") => {
            let body: serde_json::Value =
                serde_json::from_slice(&req.body).map_err(|_| (400, "not JSON".to_owned()))?;
            let prompt = &body["prompt"];
            let errors = validate(prompt, &st);
            if !errors.is_empty() {
                let e = serde_json::json!({"error": {"type": "prompt_outputs_failed_validation", "message": "Prompt outputs failed validation", "details": "", "extra_info": {}}, "node_errors": errors});
                return Ok((400, e.to_string().into_bytes()));
            }
            let nodes = prompt.as_object().unwrap();
            let of = |class: &str| {
                nodes
                    .iter()
                    .find(|(_, n)| n["class_type"] == class)
                    .map(|(_, n)| n.clone())
            };
            let input = &st.inputs[of("LoadImage").unwrap()["inputs"]["image"]
                .as_str()
                .unwrap()];
            let rgba = image::load_from_memory(input).unwrap().to_rgba8();
            let canvas = image::DynamicImage::ImageRgba8(rgba.clone()).to_rgb8();
            let mut painted = paint(&canvas, &|u, v| rgba.get_pixel(u, v).0[3] == 0);
            if wrong_size {
                painted =
                    image::imageops::resize(&painted, 64, 64, image::imageops::FilterType::Nearest);
            }
            let amount = of("RepeatLatentBatch")
                .and_then(|n| n["inputs"]["amount"].as_u64())
                .unwrap_or(1);
            let id = format!("prompt-{}", st.prompts.len());
            let files: Vec<String> = (0..amount)
                .map(|k| format!("dallebot_{id}_{k:05}_.png"))
                .collect();
            for f in &files {
                st.outputs.insert(f.clone(), png(&painted));
            }
            let failed = st.fail_at.is_some();
            if failed {
                st.failed.insert(id.clone());
            }
            let steps = of("KSampler")
                .and_then(|n| n["inputs"]["steps"].as_u64())
                .unwrap_or(1);
            let client = body["client_id"].as_str().unwrap_or("");
            // A run its client followed to the end is in the history at once; one that
            // nobody follows is still running when first asked.
            let followed = run_events(&st, client, &id, steps, failed);
            st.prompts
                .insert(id.clone(), (files, usize::from(followed)));
            json(serde_json::json!({"prompt_id": id, "number": 0, "node_errors": {}}))
        }
        ("GET", p) if p.starts_with("/history/") => {
            let id = &p["/history/".len()..];
            let failed = st.failed.contains(id);
            let fail_at = st.fail_at.clone();
            *st.history_asked.entry(id.to_owned()).or_default() += 1;
            let Some((files, polls)) = st.prompts.get_mut(id) else {
                return json(serde_json::json!({}));
            };
            *polls += 1;
            // Running while it is first asked: the history is empty until the run ends.
            if *polls < 2 {
                return json(serde_json::json!({}));
            }
            let status = if failed {
                let (node, class, message) = fail_at.unwrap();
                serde_json::json!({"status_str": "error", "completed": false, "messages": [["execution_start", {"prompt_id": id}], ["execution_error", {"prompt_id": id, "node_id": node, "node_type": class, "exception_message": message}]]})
            } else {
                serde_json::json!({"status_str": "success", "completed": true, "messages": []})
            };
            let images: Vec<_> = files
                .iter()
                .map(|f| serde_json::json!({"filename": f, "subfolder": "", "type": "output"}))
                .collect();
            let outputs = if failed {
                serde_json::json!({})
            } else {
                serde_json::json!({"9": {"images": images}})
            };
            json(serde_json::json!({ id: {"prompt": [], "outputs": outputs, "status": status} }))
        }
        // This server has no event stream: what aiohttp answers for a route it lacks.
        ("GET", "/ws") => Ok((404, b"404: Not Found".to_vec())),
        ("GET", "/view") => {
            let query = req.path.split_once('?').map_or("", |q| q.1);
            let name = query
                .split('&')
                .find_map(|kv| kv.strip_prefix("filename="))
                .unwrap_or("");
            if !query.contains("type=output") {
                return Err((404, "wrong type".into()));
            }
            st.outputs
                .get(name)
                .map(|b| (200, b.clone()))
                .ok_or((404, "no such file".into()))
        }
        _ => Err((404, format!("no route {} {}", req.method, req.path))),
    }
}

/// `POST /v1/chat/completions` with an image part, checked as OpenAI's and Ollama's APIs
/// take it; answers `caption(image)` as the message's content.
pub fn chat_completions(req: &Request, caption: &(dyn Fn(&RgbImage) -> String + Sync)) -> Answer {
    let bad = |why: &str| Err((400, why.to_owned()));
    if req.method != "POST" || req.path != "/v1/chat/completions" {
        return Err((404, format!("no route {} {}", req.method, req.path)));
    }
    let Ok(body) = serde_json::from_slice::<serde_json::Value>(&req.body) else {
        return bad("body is not JSON");
    };
    if body["model"].as_str().is_none_or(str::is_empty) {
        return bad("model is required");
    }
    let Some(parts) = body["messages"][0]["content"].as_array() else {
        return bad("messages[0].content is not an array of parts");
    };
    if !parts
        .iter()
        .any(|p| p["type"] == "text" && p["text"].is_string())
    {
        return bad("no text part");
    }
    let Some(url) = parts
        .iter()
        .find(|p| p["type"] == "image_url")
        .and_then(|p| p["image_url"]["url"].as_str())
    else {
        return bad("no image_url part");
    };
    let Some(data) = url.strip_prefix("data:image/png;base64,") else {
        return bad("image URLs are not supported, use base64 data");
    };
    let Ok(img) = dallebot_services::decode_image("fake", data) else {
        return bad("invalid image input");
    };
    let answer = serde_json::json!({
        "id": "chatcmpl-1", "object": "chat.completion", "created": 1_700_000_000, "model": body["model"],
        "choices": [{"index": 0, "message": {"role": "assistant", "content": caption(&img), "refusal": null}, "finish_reason": "stop"}],
        "usage": {"prompt_tokens": 10, "completion_tokens": 5, "total_tokens": 15}
    });
    Ok((200, answer.to_string().into_bytes()))
}

/// One part of a multipart body.
pub struct Part {
    pub name: String,
    pub filename: Option<String>,
    pub content_type: Option<String>,
    pub data: Vec<u8>,
}

/// Parses `multipart/form-data` strictly (RFC 7578): a boundary in the content type, every
/// part with a `Content-Disposition: form-data; name=...`, the closing delimiter present.
pub fn multipart(content_type: &str, body: &[u8]) -> Result<Vec<Part>, String> {
    let boundary = content_type
        .split(';')
        .map(str::trim)
        .find_map(|p| p.strip_prefix("boundary="))
        .ok_or("no boundary in the content type")?
        .trim_matches('"');
    if !content_type.starts_with("multipart/form-data") {
        return Err(format!(
            "content type `{content_type}` is not multipart/form-data"
        ));
    }
    let delim = format!("--{boundary}");
    let mut parts = Vec::new();
    let mut rest = body
        .strip_prefix(delim.as_bytes())
        .ok_or("the body does not start with the boundary")?;
    loop {
        if rest.starts_with(b"--") {
            return Ok(parts);
        }
        rest = rest
            .strip_prefix(b"\r\n")
            .ok_or("no CRLF after a boundary")?;
        let end = find(rest, b"\r\n\r\n").ok_or("a part without headers' end")?;
        let head = std::str::from_utf8(&rest[..end]).map_err(|_| "headers not UTF-8")?;
        let after = &rest[end + 4..];
        let close = format!("\r\n{delim}");
        let stop = find(after, close.as_bytes()).ok_or("a part without a closing boundary")?;
        let mut part = Part {
            name: String::new(),
            filename: None,
            content_type: None,
            data: after[..stop].to_vec(),
        };
        for line in head.split("\r\n") {
            let (k, v) = line.split_once(':').ok_or("a malformed part header")?;
            if k.eq_ignore_ascii_case("content-disposition") {
                if !v.trim().starts_with("form-data") {
                    return Err("a part not form-data".into());
                }
                for p in v.split(';').map(str::trim) {
                    if let Some(n) = p.strip_prefix("name=") {
                        part.name = n.trim_matches('"').to_owned();
                    } else if let Some(f) = p.strip_prefix("filename=") {
                        part.filename = Some(f.trim_matches('"').to_owned());
                    }
                }
            } else if k.eq_ignore_ascii_case("content-type") {
                part.content_type = Some(v.trim().to_owned());
            }
        }
        if part.name.is_empty() {
            return Err("a part without a name".into());
        }
        parts.push(part);
        rest = &after[stop + 2 + delim.len()..];
    }
}

fn find(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

/// The scene a test sends: a grey table with a red box (kept) and a blue disc (movable:
/// its surroundings editable).
pub fn scene() -> (RgbImage, GrayImage) {
    let img = RgbImage::from_fn(320, 240, |u, v| {
        if (40..100).contains(&u) && (40..100).contains(&v) {
            Rgb([200, 30, 30])
        } else if ((u as i32 - 220).pow(2) + (v as i32 - 150).pow(2)) < 900 {
            Rgb([30, 30, 200])
        } else {
            Rgb([150, 150, 150])
        }
    });
    let editable = GrayImage::from_fn(320, 240, |u, _| Luma([if u >= 140 { 255 } else { 0 }]));
    (img, editable)
}

/// What a generator "paints": the disc moved to the left of the editable half, drawn as
/// the fake's own instance (a different blue), on the canvas it was sent.
pub fn repaint(canvas: &RgbImage, editable: &dyn Fn(u32, u32) -> bool) -> RgbImage {
    let (w, h) = canvas.dimensions();
    RgbImage::from_fn(w, h, |u, v| {
        if !editable(u, v) {
            return *canvas.get_pixel(u, v);
        }
        let (cu, cv) = (w as i32 * 6 / 10, h as i32 / 3);
        let r = (w.min(h) / 10) as i32;
        if (u as i32 - cu).pow(2) + (v as i32 - cv).pow(2) < r * r {
            Rgb([40, 40, 220])
        } else {
            Rgb([150, 150, 150])
        }
    })
}

pub fn png(img: &RgbImage) -> Vec<u8> {
    dallebot_services::png(img)
}

/// A batch of `count` images of [`scene`] from `g`.
pub fn batch(
    g: &mut dallebot_services::Generations,
    count: usize,
) -> Result<Vec<dallebot_services::Generated>, dallebot_services::ServiceError> {
    let (img, editable) = scene();
    g.batch(
        "A blue disc and a red box, neatly arranged.",
        &img,
        &editable,
        count,
        7,
    )
}

//! The rating study in a real browser: headless Chromium (Debian's `chromium-headless-shell`,
//! which `tools/setup` installs) driven through the DevTools protocol. Three raters rate
//! twelve images with the keyboard alone at a phone's width; the server is killed with
//! SIGKILL mid-study and started again; every acknowledged rating is in SQLite exactly
//! once, and `study report`'s figures equal the ones computed here by hand. Hostile form
//! input is refused with 4xx and stores nothing.

mod common;
use common::*;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SCENES: [&str; 4] = ["desk-1", "dining-1", "dining-2", "fruit-1"];
const METHODS: [&str; 3] = ["dall-e-bot", "geometric", "rand-no-coll"];

/// Twelve arrangements to rate: synthetic tables, each a different image.
fn scenes(dir: &Path) {
    for (s, scene) in SCENES.iter().enumerate() {
        for (m, method) in METHODS.iter().enumerate() {
            let options = dallebot_scene::synth::Options {
                px: 320,
                table_m: 0.54,
                kind: Some(scene.split('-').next().unwrap().parse().unwrap()),
            };
            let seed = 100 + (s * 3 + m) as u64;
            let view = dallebot_scene::render(&dallebot_scene::synth::random_scene(seed, &options));
            let d = dir.join(scene);
            std::fs::create_dir_all(&d).unwrap();
            view.rgb.save(d.join(format!("{method}.png"))).unwrap();
        }
    }
}

/// The rating the test gives: every value from 1 to 10 occurs.
fn rating_for(rater: usize, scene: &str, method: &str) -> u8 {
    let s = SCENES.iter().position(|x| *x == scene).unwrap();
    let m = METHODS.iter().position(|x| *x == method).unwrap();
    1 + ((rater * 7 + s * 3 + m * 5) % 10) as u8
}

struct Server {
    child: Child,
}

impl Server {
    fn start(scenes: &Path, db: &Path, port: u16) -> Server {
        let child = Command::new(env!("CARGO_BIN_EXE_dallebot"))
            .args([
                "study",
                "serve",
                "--scenes",
                path_str(scenes),
                "--db",
                path_str(db),
            ])
            .args(["--bind", &format!("127.0.0.1:{port}")])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let t = Instant::now();
        while TcpStream::connect(("127.0.0.1", port)).is_err() {
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "the server did not start"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        Server { child }
    }

    /// SIGKILL: no chance to finish anything.
    fn kill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One HTTP/1.1 request; the status, the headers and the body of the answer.
fn http(port: u16, request: &[u8]) -> (u16, String, Vec<u8>) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    s.write_all(request).unwrap();
    let mut answer = Vec::new();
    s.read_to_end(&mut answer).unwrap();
    let split = answer
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .expect("an HTTP answer");
    let head = String::from_utf8_lossy(&answer[..split]).into_owned();
    let status = head.split(' ').nth(1).unwrap().parse().unwrap();
    (status, head, answer[split + 4..].to_vec())
}

/// A request that says its body is `length` bytes and sends none of it: the server must
/// refuse it from the header alone.
fn post_claiming(port: u16, path: &str, length: usize) -> u16 {
    let req = format!(
        "POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/x-www-form-urlencoded\r\nContent-Length: {length}\r\nConnection: close\r\n\r\n"
    );
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    s.write_all(req.as_bytes()).unwrap();
    let mut line = [0u8; 12];
    s.read_exact(&mut line).unwrap();
    String::from_utf8_lossy(&line[9..12]).parse().unwrap()
}

fn post_form(port: u16, path: &str, content_type: &str, body: &[u8]) -> (u16, String, Vec<u8>) {
    let mut req = format!(
        "POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    )
    .into_bytes();
    req.extend_from_slice(body);
    http(port, &req)
}

/// Chromium's binary: Debian's headless shell or full browser, else one on the PATH.
fn browser() -> Option<PathBuf> {
    let installed = [
        "/usr/lib/chromium/chromium-headless-shell",
        "/usr/lib/chromium/chromium",
    ];
    let on_path = ["chromium-headless-shell", "chromium", "chromium-browser"];
    let path = std::env::var_os("PATH").unwrap_or_default();
    installed
        .into_iter()
        .map(PathBuf::from)
        .find(|p| p.exists())
        .or_else(|| {
            on_path.iter().find_map(|name| {
                std::env::split_paths(&path)
                    .map(|d| d.join(name))
                    .find(|p| p.exists())
            })
        })
}

/// The DevTools protocol over one WebSocket, commands sent to one page's session.
struct Browser {
    child: Child,
    ws: tungstenite::WebSocket<TcpStream>,
    next: u64,
    session: String,
    _profile: tempfile::TempDir,
}

impl Browser {
    fn launch() -> Browser {
        let exe = browser().expect(
            "headless Chromium: apt-get install chromium-headless-shell (tools/setup does)",
        );
        let profile = tempfile::tempdir().unwrap();
        let child = Command::new(exe)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
            ])
            .arg("--remote-debugging-port=0")
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg("about:blank")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            // Its own process group: its helper processes go when the test kills it.
            .process_group(0)
            .spawn()
            .unwrap();
        let active = profile.path().join("DevToolsActivePort");
        let t = Instant::now();
        let text = loop {
            match std::fs::read_to_string(&active) {
                Ok(t) if t.lines().count() >= 2 => break t,
                _ => {}
            }
            assert!(
                t.elapsed() < Duration::from_secs(30),
                "Chromium did not start"
            );
            std::thread::sleep(Duration::from_millis(50));
        };
        let mut lines = text.lines();
        let port: u16 = lines.next().unwrap().trim().parse().unwrap();
        let path = lines.next().unwrap().trim().to_owned();
        let stream = TcpStream::connect(("127.0.0.1", port)).unwrap();
        stream
            .set_read_timeout(Some(Duration::from_secs(30)))
            .unwrap();
        let (ws, _) =
            tungstenite::client::client(format!("ws://127.0.0.1:{port}{path}"), stream).unwrap();
        let mut b = Browser {
            child,
            ws,
            next: 1,
            session: String::new(),
            _profile: profile,
        };
        let target = b.call("Target.createTarget", json!({"url": "about:blank"}));
        let attached = b.call(
            "Target.attachToTarget",
            json!({"targetId": target["targetId"], "flatten": true}),
        );
        b.session = attached["sessionId"].as_str().unwrap().to_owned();
        // Focus as a visible page has it (autofocus, key events), on a phone's screen.
        b.call(
            "Emulation.setFocusEmulationEnabled",
            json!({"enabled": true}),
        );
        b.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": 390, "height": 844, "deviceScaleFactor": 1, "mobile": true}),
        );
        b
    }

    /// A command, to the page once attached; its result.
    fn call(&mut self, method: &str, params: Value) -> Value {
        let answer = self.send(method, params);
        assert!(answer.get("error").is_none(), "{method}: {answer}");
        answer["result"].clone()
    }

    /// A command's whole answer, an error included.
    fn send(&mut self, method: &str, params: Value) -> Value {
        let id = self.next;
        self.next += 1;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if !self.session.is_empty() {
            msg["sessionId"] = json!(self.session);
        }
        self.ws
            .send(tungstenite::Message::text(msg.to_string()))
            .unwrap();
        loop {
            let tungstenite::Message::Text(text) = self.ws.read().unwrap() else {
                continue;
            };
            let v: Value = serde_json::from_str(&text).unwrap();
            if v["id"] == json!(id) {
                return v;
            }
        }
    }

    /// The value of `expression` in the page; null while a navigation has no page to ask.
    fn eval(&mut self, expression: &str) -> Value {
        let r = self.send(
            "Runtime.evaluate",
            json!({"expression": expression, "returnByValue": true}),
        );
        r["result"]["result"]["value"].clone()
    }

    /// Waits until `expression` is true in a loaded page.
    fn wait(&mut self, expression: &str, what: &str) {
        let t = Instant::now();
        let full = format!("document.readyState === 'complete' && ({expression})");
        while self.eval(&full) != json!(true) {
            assert!(t.elapsed() < Duration::from_secs(20), "waiting for {what}");
            std::thread::sleep(Duration::from_millis(30));
        }
    }

    fn go(&mut self, url: &str) {
        self.call("Page.navigate", json!({"url": url}));
        self.wait(&format!("location.href === {}", json!(url)), url);
    }

    /// A key pressed and released, as a keyboard sends it.
    fn key(&mut self, key: &str, code: &str, vk: u32) {
        let text = if key == "Enter" { "\r" } else { key };
        for kind in ["keyDown", "keyUp"] {
            let mut p =
                json!({"type": kind, "key": key, "code": code, "windowsVirtualKeyCode": vk});
            if kind == "keyDown" {
                p["text"] = json!(text);
            }
            self.call("Input.dispatchKeyEvent", p);
        }
    }

    /// The digit key for `rating` (0 for 10).
    fn rate(&mut self, rating: u8) {
        let digit = (rating % 10).to_string();
        let vk = 48 + (rating % 10) as u32;
        self.key(&digit, &format!("Digit{digit}"), vk);
    }

    /// The image shown: its id, or `None` on the last page.
    fn shown(&mut self) -> Option<String> {
        self.eval("(document.querySelector('input[name=item]')||{}).value||null")
            .as_str()
            .map(str::to_owned)
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        // SAFETY: kill only signals the process group the browser leads.
        unsafe { libc::kill(-(self.child.id() as i32), libc::SIGKILL) };
        let _ = self.child.wait();
    }
}

/// Which scene and method an image id shows, by its bytes.
fn identify(port: u16, id: &str, files: &BTreeMap<Vec<u8>, (String, String)>) -> (String, String) {
    let req = format!("GET /image/{id} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
    let (status, _, body) = http(port, req.as_bytes());
    assert_eq!(status, 200);
    files.get(&body).expect("one of the study's images").clone()
}

#[test]
fn three_raters_rate_twelve_images_by_keyboard_through_a_server_kill_and_nothing_is_lost() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("scenes");
    scenes(&dir);
    let files: BTreeMap<Vec<u8>, (String, String)> = SCENES
        .iter()
        .flat_map(|s| METHODS.iter().map(move |m| (*s, *m)))
        .map(|(s, m)| {
            let bytes = std::fs::read(dir.join(s).join(format!("{m}.png"))).unwrap();
            (bytes, (s.to_owned(), m.to_owned()))
        })
        .collect();
    let db = tmp.path().join("study.sqlite");
    let port = free_ports(1)[0];
    let base = format!("http://127.0.0.1:{port}");
    let mut server = Some(Server::start(&dir, &db, port));
    let mut browser = Browser::launch();
    // (rater, scene, method) -> rating, as acknowledged by the next page showing.
    let mut given: BTreeMap<(String, String, String), u8> = BTreeMap::new();
    let mut raters = Vec::new();
    let mut killed = false;
    for r in 0..3 {
        browser.go(&format!("{base}/"));
        // Keyboard only: Begin has the focus.
        browser.wait(
            "document.activeElement && document.activeElement.tagName === 'BUTTON'",
            "Begin focused",
        );
        browser.key("Enter", "Enter", 13);
        browser.wait("location.pathname.startsWith('/rate/')", "the first image");
        let rater = browser
            .eval("location.pathname.slice(6)")
            .as_str()
            .unwrap()
            .to_owned();
        raters.push(rater.clone());
        let mut count = 0;
        while let Some(id) = browser.shown() {
            // The page at a phone's width: nothing wider than the screen, all ten buttons.
            let fits = browser.eval(
                "document.documentElement.scrollWidth <= innerWidth && [...document.querySelectorAll('button')].filter(b => b.getBoundingClientRect().right <= innerWidth).length === 10",
            );
            assert_eq!(fits, json!(true), "the page fits a phone's width");
            let (scene, method) = identify(port, &id, &files);
            let rating = rating_for(r, &scene, &method);
            browser.rate(rating);
            if r == 1 && count == 5 && !killed {
                // Mid-study, the key just pressed: killed before or after it stored the
                // rating, which this test cannot know and the database must not mind.
                killed = true;
                server.take().unwrap().kill();
                server = Some(Server::start(&dir, &db, port));
                browser.go(&format!("{base}/rate/{rater}"));
                if browser.shown().as_deref() != Some(id.as_str()) {
                    given.insert((rater.clone(), scene, method), rating);
                    count += 1;
                }
                continue;
            }
            browser.wait(
                &format!(
                    "(document.querySelector('input[name=item]')||{{}}).value !== {}",
                    json!(id)
                ),
                "the next image",
            );
            given.insert((rater.clone(), scene, method), rating);
            count += 1;
        }
        assert_eq!(browser.eval("document.title"), json!("Thank you"));
        assert_eq!(count, 12, "rater {r} rated every image once");
    }
    assert!(killed);
    // The README's pictures, when asked for: a fresh rater's first image, and the plot.
    let docs = std::env::var_os("DALLEBOT_STUDY_DOCS").map(PathBuf::from);
    if let Some(docs) = &docs {
        browser.go(&format!("{base}/"));
        browser.key("Enter", "Enter", 13);
        browser.wait("location.pathname.startsWith('/rate/')", "the first image");
        let shot = browser.call("Page.captureScreenshot", json!({"format": "png"}));
        use base64::Engine;
        let png = base64::engine::general_purpose::STANDARD
            .decode(shot["data"].as_str().unwrap())
            .unwrap();
        std::fs::write(docs.join("study-page.png"), png).unwrap();
    }
    drop(browser);

    // Every acknowledged rating, exactly once, with the value given.
    let stored = dallebot_study::store::Store::open(&db)
        .unwrap()
        .ratings()
        .unwrap();
    assert_eq!(stored.len(), 36);
    let in_db: BTreeMap<(String, String, String), u8> = stored
        .iter()
        .map(|s| {
            (
                (s.rater.clone(), s.scene.clone(), s.method.clone()),
                s.rating,
            )
        })
        .collect();
    assert_eq!(in_db.len(), 36, "no rating twice");
    assert_eq!(in_db, given);

    report_matches_a_hand_computation(&db, &given, docs.as_deref().unwrap_or(tmp.path()));
    hostile_input_is_refused(port, &db);
    drop(server);
}

/// `study report --json` against mean and sample standard deviation computed here.
fn report_matches_a_hand_computation(
    db: &Path,
    given: &BTreeMap<(String, String, String), u8>,
    dir: &Path,
) {
    let plot = dir.join("study-plot.svg");
    let o = dallebot(&[
        "study",
        "report",
        "--db",
        path_str(db),
        "--json",
        "--plot",
        path_str(&plot),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let t: Value = serde_json::from_str(&stdout(&o)).unwrap();
    assert_eq!(t["scenes"], json!(["desk", "dining", "fruit"]));
    assert_eq!(
        (t["ratings"].as_u64(), t["raters"].as_u64()),
        (Some(36), Some(3))
    );
    for row in t["rows"].as_array().unwrap() {
        let method = row["method"].as_str().unwrap();
        let mut means = Vec::new();
        for (k, scene) in ["desk", "dining", "fruit"].iter().enumerate() {
            let xs: Vec<f64> = given
                .iter()
                .filter(|((_, s, m), _)| m == method && s.starts_with(&format!("{scene}-")))
                .map(|(_, &r)| r as f64)
                .collect();
            let n = xs.len() as f64;
            let mean = xs.iter().sum::<f64>() / n;
            let std = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
            let cell = &row["cells"][k];
            assert_eq!(
                cell["n"].as_u64(),
                Some(xs.len() as u64),
                "{method} {scene}"
            );
            assert!(
                (cell["mean"].as_f64().unwrap() - mean).abs() < 1e-12,
                "{method} {scene}"
            );
            assert!(
                (cell["std"].as_f64().unwrap() - std).abs() < 1e-12,
                "{method} {scene}"
            );
            means.push(mean);
        }
        let mean = means.iter().sum::<f64>() / 3.0;
        assert!(
            (row["mean"].as_f64().unwrap() - mean).abs() < 1e-12,
            "{method}"
        );
    }
    let svg = std::fs::read_to_string(&plot).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("rand-no-coll"));
    // The text form prints the paper's figures beside.
    let o = dallebot(&["study", "report", "--db", path_str(db)]);
    assert!(stdout(&o).contains("8.01 ± 2.03"), "{}", stdout(&o));
}

fn hostile_input_is_refused(port: u16, db: &Path) {
    let count = || {
        dallebot_study::store::Store::open(db)
            .unwrap()
            .ratings()
            .unwrap()
            .len()
    };
    let before = count();
    // A rater of its own, to whom every image is still new.
    let (status, head, _) = post_form(port, "/start", "application/x-www-form-urlencoded", b"");
    assert_eq!(status, 303, "{head}");
    let location = head
        .lines()
        .find_map(|l| {
            l.strip_prefix("location: ")
                .or(l.strip_prefix("Location: "))
        })
        .unwrap()
        .trim()
        .to_owned();
    let rater_path = location.clone();
    // A real item id, read from the rater's page.
    let req = format!("GET {location} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n");
    let (_, _, page) = http(port, req.as_bytes());
    let page = String::from_utf8(page).unwrap();
    let item = page
        .split("name=\"item\" value=\"")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .unwrap()
        .to_owned();
    let form = "application/x-www-form-urlencoded";
    let cases: Vec<(String, &str, Vec<u8>)> = vec![
        (
            rater_path.clone(),
            form,
            format!("item={item}&rating=11").into_bytes(),
        ),
        (
            rater_path.clone(),
            form,
            format!("item={item}&rating=0").into_bytes(),
        ),
        (
            rater_path.clone(),
            form,
            format!("item={item}&rating=seven").into_bytes(),
        ),
        (
            rater_path.clone(),
            form,
            format!("item={item}&rating=5.5").into_bytes(),
        ),
        (
            rater_path.clone(),
            form,
            format!("item={item}").into_bytes(),
        ),
        (
            rater_path.clone(),
            form,
            b"item=0123456789abcdef&rating=5".to_vec(),
        ),
        (
            rater_path.clone(),
            "application/json",
            format!("{{\"item\":\"{item}\",\"rating\":\"5\"}}").into_bytes(),
        ),
        (
            "/rate/ffffffffffffffff".into(),
            form,
            format!("item={item}&rating=5").into_bytes(),
        ),
        (
            "/rate/..%2Fetc".into(),
            form,
            format!("item={item}&rating=5").into_bytes(),
        ),
    ];
    for (path, content_type, body) in &cases {
        let (status, head, _) = post_form(port, path, content_type, body);
        assert!(
            (400..500).contains(&status),
            "{path} {}: {head}",
            body.len()
        );
        assert_eq!(count(), before, "nothing stored for {path}");
    }
    // A 1 MiB body.
    assert_eq!(post_claiming(port, &rater_path, 1 << 20), 413);
    assert_eq!(count(), before);
    let (status, ..) = http(
        port,
        b"GET /image/0123456789abcdef HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(status, 404);
    // And the same rater's valid rating is stored, once however often it is sent.
    for _ in 0..2 {
        let (status, ..) = post_form(
            port,
            &rater_path,
            form,
            format!("item={item}&rating=4").as_bytes(),
        );
        assert_eq!(status, 303);
    }
    assert_eq!(count(), before + 1);
}

//! ComfyUI: the image (alpha 0 where the model may paint; `LoadImage` makes its mask from
//! 1 - alpha) goes up by `POST /upload/image`, an API-format workflow by `POST /prompt`, the
//! run is followed over `/ws` ([`events`]) or, on a server without it, by polling
//! `GET /history/{id}`, and the images come from `GET /view`.
//! The shipped workflow (checkpoint, prompts, image and mask, VAE-encode-for-inpaint,
//! sampler, decode, save) can be replaced by a user's own, naming the nodes to fill.

use crate::canvas::{alpha_mask, fit};
use crate::http::{Http, Notify};
use crate::{Generator, Job, ServiceError, png_rgba};
use reqwest::blocking::multipart::{Form, Part};
use serde_json::{Value, json};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

mod events;

const SERVICE: &str = "comfyui";

/// The longest wait for a connection (the run's timeout when shorter).
const CONNECT: Duration = Duration::from_secs(10);

/// The shipped inpainting workflow, in ComfyUI's API format.
pub const TEMPLATE: &str = include_str!("comfyui_inpaint.json");

/// Which nodes of a workflow take what is filled in (node ids as strings).
#[derive(Clone, Debug, PartialEq)]
pub struct Slots {
    pub checkpoint: String,
    pub positive: String,
    pub negative: String,
    pub image: String,
    pub sampler: String,
    /// A `RepeatLatentBatch` (its `amount` is the images per request), or empty.
    pub batch: String,
    pub save: String,
}

impl Default for Slots {
    /// The shipped workflow's nodes.
    fn default() -> Self {
        let s = |x: &str| x.to_owned();
        Slots {
            checkpoint: s("1"),
            positive: s("2"),
            negative: s("3"),
            image: s("4"),
            sampler: s("7"),
            batch: s("6"),
            save: s("9"),
        }
    }
}

impl Slots {
    /// `checkpoint=1,positive=2,...`: the names of [`Slots`]' fields; those left out keep
    /// the shipped workflow's ids.
    pub fn parse(text: &str) -> Result<Slots, String> {
        let mut s = Slots::default();
        for pair in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (k, v) = pair
                .split_once('=')
                .ok_or_else(|| format!("`{pair}` is not slot=node"))?;
            let v = v.trim().to_owned();
            match k.trim() {
                "checkpoint" => s.checkpoint = v,
                "positive" => s.positive = v,
                "negative" => s.negative = v,
                "image" => s.image = v,
                "sampler" => s.sampler = v,
                "batch" => s.batch = v,
                "save" => s.save = v,
                other => {
                    return Err(format!(
                        "no slot `{other}`: use checkpoint, positive, negative, image, sampler, batch, save"
                    ));
                }
            }
        }
        Ok(s)
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    pub checkpoint: String,
    pub steps: u32,
    pub cfg: f64,
    pub sampler: String,
    pub scheduler: String,
    pub denoise: f64,
    pub negative_prompt: String,
    /// The workflow (API format) and its slots.
    pub workflow: Value,
    pub slots: Slots,
}

pub struct ComfyUi {
    http: Http,
    base: String,
    options: Options,
    /// How often the history is asked while a workflow runs that `/ws` does not follow.
    pub poll: Duration,
    timeout: Duration,
    /// Set once the server turned `/ws` down: it is not asked again.
    no_events: AtomicBool,
    /// Makes each request's client id its own (requests run concurrently).
    requests: AtomicU64,
}

/// Sets `inputs.<name>` of node `id`, which must exist and already have that input.
fn fill(workflow: &mut Value, id: &str, name: &str, value: Value) -> Result<(), String> {
    let node = workflow
        .get_mut(id)
        .ok_or_else(|| format!("the workflow has no node `{id}` (for {name})"))?;
    let class = node["class_type"].as_str().unwrap_or("?").to_owned();
    let inputs = node
        .get_mut("inputs")
        .and_then(Value::as_object_mut)
        .ok_or_else(|| format!("node `{id}` ({class}) has no inputs"))?;
    if !inputs.contains_key(name) {
        return Err(format!("node `{id}` ({class}) has no input `{name}`"));
    }
    inputs.insert(name.to_owned(), value);
    Ok(())
}

impl ComfyUi {
    pub fn new(
        url: &str,
        options: Options,
        timeout: Duration,
        notify: Notify,
    ) -> Result<ComfyUi, ServiceError> {
        if url.is_empty() {
            return Err(ServiceError::setup(
                SERVICE,
                "give the server's address as imagine.url (e.g. http://gpu-box:8188)",
            ));
        }
        let c = ComfyUi {
            http: Http::new(SERVICE, timeout, notify)?,
            base: url.trim_end_matches('/').to_owned(),
            options,
            poll: Duration::from_millis(500),
            timeout,
            no_events: AtomicBool::new(false),
            requests: AtomicU64::new(0),
        };
        // The workflow is filled once here, so that a wrong slot is an error before anything
        // is sent.
        c.workflow("check", "image.png", 1, 0)
            .map_err(|e| ServiceError::setup(SERVICE, e))?;
        Ok(c)
    }

    pub fn retry(&mut self) -> &mut crate::http::Retry {
        &mut self.http.retry
    }

    /// The workflow with this request's values in its slots.
    fn workflow(&self, prompt: &str, image: &str, n: u32, seed: u64) -> Result<Value, String> {
        let (o, s) = (&self.options, &self.options.slots);
        let mut w = o.workflow.clone();
        if !w.is_object() {
            return Err("the workflow is not a JSON object of nodes (ComfyUI's API format)".into());
        }
        if !o.checkpoint.is_empty() {
            fill(&mut w, &s.checkpoint, "ckpt_name", json!(o.checkpoint))?;
        }
        fill(&mut w, &s.positive, "text", json!(prompt))?;
        fill(&mut w, &s.negative, "text", json!(o.negative_prompt))?;
        fill(&mut w, &s.image, "image", json!(image))?;
        fill(&mut w, &s.sampler, "seed", json!(seed))?;
        fill(&mut w, &s.sampler, "steps", json!(o.steps))?;
        fill(&mut w, &s.sampler, "cfg", json!(o.cfg))?;
        fill(&mut w, &s.sampler, "sampler_name", json!(o.sampler))?;
        fill(&mut w, &s.sampler, "scheduler", json!(o.scheduler))?;
        fill(&mut w, &s.sampler, "denoise", json!(o.denoise))?;
        if !s.batch.is_empty() {
            fill(&mut w, &s.batch, "amount", json!(n))?;
        } else if n != 1 {
            return Err(
                "imagine.batch above 1 needs a `batch` slot (a RepeatLatentBatch node)".into(),
            );
        }
        if w.get(&s.save).is_none() {
            return Err(format!("the workflow has no node `{}` (to save)", s.save));
        }
        Ok(w)
    }

    fn upload(&self, name: &str, bytes: &[u8]) -> Result<String, ServiceError> {
        let url = format!("{}/upload/image", self.base);
        let answer: Value = self.http.json(&url, &|c| {
            let part = Part::bytes(bytes.to_vec())
                .file_name(name.to_owned())
                .mime_str("image/png")
                .expect("a valid MIME type");
            let form = Form::new()
                .part("image", part)
                .text("overwrite", "true")
                .text("type", "input");
            c.post(&url).multipart(form)
        })?;
        let stored = answer["name"]
            .as_str()
            .ok_or_else(|| ServiceError::malformed(SERVICE, "the upload's answer has no `name`"))?;
        Ok(match answer["subfolder"].as_str() {
            Some(sub) if !sub.is_empty() => format!("{sub}/{stored}"),
            _ => stored.to_owned(),
        })
    }

    /// The event stream of `client_id`, if the server has one; the first refusal is said
    /// once, and the server is not asked again.
    fn events(&self, client_id: &str) -> Option<events::Events> {
        if self.no_events.load(Ordering::Relaxed) {
            return None;
        }
        match events::Events::open(&self.base, client_id, self.timeout.min(CONNECT)) {
            Ok(e) => Some(e),
            Err(why) => {
                if !self.no_events.swap(true, Ordering::Relaxed) {
                    self.http.notify(&format!(
                        "{SERVICE}: no /ws event stream ({why}); following runs by polling /history"
                    ));
                }
                None
            }
        }
    }

    /// Queues the workflow; a validation failure names the node and what is wrong.
    fn queue(&self, workflow: &Value, client_id: &str) -> Result<String, ServiceError> {
        let url = format!("{}/prompt", self.base);
        let body = json!({ "prompt": workflow, "client_id": client_id });
        let r = self
            .http
            .send_accepting(&url, &|c| c.post(&url).json(&body), Some(400))?;
        let refused = r.status().as_u16() == 400;
        let bytes = self.http.body(r)?;
        if refused {
            return Err(node_error(&String::from_utf8_lossy(&bytes)));
        }
        let answer: Value = serde_json::from_slice(&bytes)
            .map_err(|e| ServiceError::malformed(SERVICE, format!("/prompt answered: {e}")))?;
        answer["prompt_id"]
            .as_str()
            .map(str::to_owned)
            .ok_or_else(|| ServiceError::malformed(SERVICE, "/prompt answered no `prompt_id`"))
    }

    /// Polls the history until the prompt is done (by `deadline`); its entry.
    fn wait(&self, id: &str, deadline: Instant) -> Result<Value, ServiceError> {
        let url = format!("{}/history/{id}", self.base);
        loop {
            let h: Value = self.http.json(&url, &|c| c.get(&url))?;
            if let Some(entry) = h.get(id) {
                let status = &entry["status"];
                if status["status_str"] == "error" {
                    return Err(execution_error(status));
                }
                if status["completed"] == true || entry["outputs"].is_object() {
                    return Ok(entry.clone());
                }
            }
            if Instant::now() > deadline {
                return Err(ServiceError::Timeout {
                    service: SERVICE,
                    url,
                    seconds: self.timeout.as_secs_f64(),
                });
            }
            std::thread::sleep(self.poll);
        }
    }

    fn view(&self, image: &Value) -> Result<image::RgbImage, ServiceError> {
        let url = format!("{}/view", self.base);
        let text = |k: &str| image[k].as_str().unwrap_or("").to_owned();
        let query = [
            ("filename", text("filename")),
            ("subfolder", text("subfolder")),
            ("type", text("type")),
        ];
        let r = self.http.send(&url, &|c| c.get(&url).query(&query))?;
        let bytes = self.http.body(r)?;
        image::load_from_memory(&bytes)
            .map(|i| i.to_rgb8())
            .map_err(|e| ServiceError::malformed(SERVICE, format!("/view gave no image: {e}")))
    }
}

/// The message of a `/prompt` validation failure: `node_errors` per node, or the error.
fn node_error(body: &str) -> ServiceError {
    let Ok(v) = serde_json::from_str::<Value>(body) else {
        let start: String = body.chars().take(300).collect();
        return ServiceError::malformed(SERVICE, format!("/prompt refused the workflow: {start}"));
    };
    if let Some((node, e)) = v["node_errors"].as_object().and_then(|m| m.iter().next()) {
        let errors: Vec<String> = e["errors"]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|x| {
                        format!(
                            "{}: {}",
                            x["message"].as_str().unwrap_or("?"),
                            x["details"].as_str().unwrap_or("")
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        return ServiceError::Workflow {
            service: SERVICE,
            node: node.clone(),
            class: e["class_type"].as_str().unwrap_or("?").to_owned(),
            message: errors.join("; "),
        };
    }
    ServiceError::malformed(
        SERVICE,
        format!(
            "/prompt refused the workflow: {}",
            v["error"]["message"].as_str().unwrap_or(body)
        ),
    )
}

/// The `execution_error` of a failed run's status messages.
fn execution_error(status: &Value) -> ServiceError {
    let e = status["messages"]
        .as_array()
        .and_then(|m| m.iter().find(|x| x[0] == "execution_error"))
        .map(|x| x[1].clone())
        .unwrap_or(Value::Null);
    workflow_error(&e)
}

/// An `execution_error`'s data (from the history or the event stream): node and message.
fn workflow_error(e: &Value) -> ServiceError {
    ServiceError::Workflow {
        service: SERVICE,
        node: e["node_id"].as_str().unwrap_or("?").to_owned(),
        class: e["node_type"].as_str().unwrap_or("?").to_owned(),
        message: e["exception_message"]
            .as_str()
            .unwrap_or("the run failed")
            .trim()
            .to_owned(),
    }
}

impl Generator for ComfyUi {
    fn service(&self) -> &'static str {
        SERVICE
    }

    fn model(&self) -> &str {
        &self.options.checkpoint
    }

    fn options(&self) -> String {
        format!("{}|{:?}", self.base, self.options)
    }

    fn generate(&self, job: &Job) -> Result<Vec<image::RgbImage>, ServiceError> {
        let (w, h) = job.image.dimensions();
        // Stable Diffusion works in multiples of 8; the image is its own size otherwise.
        let f = fit((w, h), ((w / 8 * 8).max(64), (h / 8 * 8).max(64)));
        let canvas = f.image_to_canvas(job.image);
        let rgba = png_rgba(&alpha_mask(&canvas, &f.mask_to_canvas(job.editable)));
        let name = format!("dallebot-{}.png", &crate::cache::key(&[&rgba])[..16]);
        let stored = self.upload(&name, &rgba)?;
        let workflow = self
            .workflow(job.prompt, &stored, job.n, job.seed)
            .map_err(|e| ServiceError::setup(SERVICE, e))?;
        // The stream is opened before the prompt is queued, so that no event is missed.
        let client_id = format!(
            "dallebot-{}-{}",
            std::process::id(),
            self.requests.fetch_add(1, Ordering::Relaxed)
        );
        let mut events = self.events(&client_id);
        let deadline = Instant::now() + self.timeout;
        let id = self.queue(&workflow, &client_id)?;
        if let Some(e) = events.as_mut() {
            let progress = |m: &str| self.http.notify(m);
            if let events::End::Lost(why) = e.follow(&id, deadline, &progress)? {
                self.http
                    .notify(&format!("{SERVICE}: {why}; polling /history for {id}"));
            }
        }
        // Done by the stream's word, the history answers at once; otherwise it is polled.
        let entry = self.wait(&id, deadline)?;
        let images = entry["outputs"][&self.options.slots.save]["images"]
            .as_array()
            .cloned()
            .unwrap_or_default();
        if images.len() < job.n as usize {
            return Err(ServiceError::malformed(
                SERVICE,
                format!(
                    "asked for {} images, node {} saved {}",
                    job.n,
                    self.options.slots.save,
                    images.len()
                ),
            ));
        }
        images[..job.n as usize]
            .iter()
            .map(|i| f.answer(SERVICE, self.view(i)?))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options() -> Options {
        Options {
            checkpoint: "sd15-inpainting.safetensors".into(),
            steps: 20,
            cfg: 7.0,
            sampler: "euler".into(),
            scheduler: "normal".into(),
            denoise: 1.0,
            negative_prompt: String::new(),
            workflow: serde_json::from_str(TEMPLATE).unwrap(),
            slots: Slots::default(),
        }
    }

    #[test]
    fn the_shipped_workflow_fills_and_a_wrong_slot_is_named() {
        let c = ComfyUi::new(
            "http://127.0.0.1:1",
            options(),
            Duration::from_secs(1),
            std::sync::Arc::new(|_: &str| {}),
        )
        .unwrap();
        let w = c.workflow("a fork", "x.png", 3, 9).unwrap();
        assert_eq!(w["2"]["inputs"]["text"], "a fork");
        assert_eq!(w["4"]["inputs"]["image"], "x.png");
        assert_eq!(w["6"]["inputs"]["amount"], 3);
        assert_eq!(w["7"]["inputs"]["seed"], 9);
        assert_eq!(w["1"]["inputs"]["ckpt_name"], "sd15-inpainting.safetensors");
        let mut o = options();
        o.slots = Slots::parse("sampler=42").unwrap();
        let e = ComfyUi::new(
            "http://127.0.0.1:1",
            o,
            Duration::from_secs(1),
            std::sync::Arc::new(|_: &str| {}),
        )
        .err()
        .unwrap()
        .to_string();
        assert!(e.contains("no node `42`"), "{e}");
        assert!(Slots::parse("sampler").is_err() && Slots::parse("vae=3").is_err());
    }
}

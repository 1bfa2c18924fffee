//! Clients of the services a lab points the pipeline at: image generators that inpaint a
//! goal arrangement (OpenAI's image edits, AUTOMATIC1111/Forge's img2img), sharing one HTTP
//! core ([`http`]: timeouts, retries, `Retry-After`, secrets redacted), a content-addressed
//! [`cache`] of answers, and [`Generations`], which splits a batch into requests, runs them
//! concurrently, keeps to the run's image budget and pastes the kept pixels back.
//!
//! The crate knows images and masks, not the pipeline's messages: the `imagine` operator
//! adapts it.

pub mod cache;
pub mod canvas;
pub mod chat;
pub mod comfyui;
mod error;
pub mod http;
pub mod openai;
pub mod sdapi;

pub use error::ServiceError;
use image::{GrayImage, RgbImage};
use std::time::Instant;

/// One request to a generator.
pub struct Job<'a> {
    pub prompt: &'a str,
    pub image: &'a RgbImage,
    /// 255 where the generator may paint, 0 where the image must stay.
    pub editable: &'a GrayImage,
    pub n: u32,
    pub seed: u64,
}

/// A generator behind a service.
pub trait Generator: Send + Sync {
    /// The backend's name (`openai`, `sdapi`), in errors and the cache's key.
    fn service(&self) -> &'static str;
    fn model(&self) -> &str;
    /// Every option that changes the answer besides the job (the cache's key).
    fn options(&self) -> String;
    /// `job.n` images at the job image's size.
    fn generate(&self, job: &Job) -> Result<Vec<RgbImage>, ServiceError>;
}

/// A generated goal image.
pub struct Generated {
    pub image: RgbImage,
    /// How much the service had changed the pixels it was to keep (mean grey levels),
    /// before they were pasted back.
    pub kept_changed: f64,
    pub cached: bool,
    /// Seconds from the batch's start to this image's arrival.
    pub seconds: f64,
}

/// What a run cost.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Counters {
    /// Images asked of the service.
    pub requested: usize,
    /// Images taken from the cache instead.
    pub cached: usize,
    /// Images of requests that failed.
    pub failed: usize,
}

/// Takes a request's images as they arrive: (index of its first image in the batch, the
/// batch's size, the images, the run's cost so far).
pub type Arrived<'a> = dyn FnMut(usize, usize, Vec<Generated>, &Counters) + 'a;

/// A request's answer: (request, images asked, answer).
type Answered = (usize, u32, Result<Vec<Generated>, ServiceError>);

/// A run's generations: the generator, its cache, and the run's limits.
pub struct Generations {
    pub generator: Box<dyn Generator>,
    pub cache: Option<cache::Cache>,
    /// Images per request.
    pub per_request: u32,
    /// Requests in flight at once.
    pub concurrency: usize,
    /// Images a run may ask the service for, in all (a user pays per image).
    pub max_images: usize,
    pub counters: Counters,
}

impl Generations {
    /// A run's generations with `generator`: one image a request, 4 in flight, at most 16
    /// images, no cache.
    pub fn new(generator: Box<dyn Generator>) -> Generations {
        Generations {
            generator,
            cache: None,
            per_request: 1,
            concurrency: 4,
            max_images: 16,
            counters: Counters::default(),
        }
    }

    /// `count` images for one batch, as requests of `per_request` images (request `k`
    /// seeded `seed + k`), `concurrency` at a time, in request order. Every answer is
    /// cached as it arrives, so a failure loses nothing already paid for. Never asks for
    /// more than `max_images` in all.
    pub fn batch(
        &mut self,
        prompt: &str,
        image: &RgbImage,
        editable: &GrayImage,
        count: usize,
        seed: u64,
    ) -> Result<Vec<Generated>, ServiceError> {
        let mut out: Vec<(usize, Vec<Generated>)> = Vec::new();
        self.batch_each(
            prompt,
            image,
            editable,
            count,
            seed,
            &mut |first, _, images, _| out.push((first, images)),
        )?;
        out.sort_by_key(|(first, _)| *first);
        Ok(out.into_iter().flat_map(|(_, images)| images).collect())
    }

    /// [`Generations::batch`], handing each request's images to `arrived(first, of,
    /// images, counters)` as they come (the cache's first, then the service's in the order they
    /// are answered): `first` is the index of the request's first image in the batch,
    /// `of` the batch's size (smaller than `count` when the budget cut it).
    pub fn batch_each(
        &mut self,
        prompt: &str,
        image: &RgbImage,
        editable: &GrayImage,
        count: usize,
        seed: u64,
        arrived: &mut Arrived,
    ) -> Result<(), ServiceError> {
        let start = Instant::now();
        let requests = self.requests(prompt, image, editable, count, seed);
        let cached: Vec<Option<Vec<Generated>>> = requests
            .iter()
            .map(|(_, _, key)| self.cached(key, image, editable))
            .collect();
        // What the cache does not hold is asked for, as far as the budget goes: a batch
        // the budget cannot cover comes back smaller, and one it cannot start fails.
        let mut asked = Vec::new();
        for (k, r) in requests.iter().enumerate() {
            let left = self.max_images.saturating_sub(self.counters.requested);
            if cached[k].is_some() || left == 0 {
                continue;
            }
            let n = r.1.min(left as u32);
            self.counters.requested += n as usize;
            asked.push((k, n));
        }
        if asked.is_empty() && cached.iter().any(Option::is_none) {
            return Err(ServiceError::Budget {
                limit: self.max_images,
                used: self.counters.requested,
            });
        }
        // Where each request's images go in the batch: request order, whatever the arrival.
        let mut first = vec![0; requests.len()];
        let mut of = 0;
        for (k, c) in cached.iter().enumerate() {
            first[k] = of;
            of += match c {
                Some(images) => images.len(),
                None => asked
                    .iter()
                    .find(|(a, _)| *a == k)
                    .map_or(0, |(_, n)| *n as usize),
            };
        }
        for (k, images) in cached.into_iter().enumerate() {
            if let Some(images) = images {
                arrived(first[k], of, images, &self.counters);
            }
        }
        let mut first_error = None;
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::scope(|s| {
            let generator = self.generator.as_ref();
            let concurrency = self.concurrency;
            ask(
                s,
                generator,
                concurrency,
                (prompt, image, editable),
                &requests,
                &asked,
                start,
                tx,
            );
            for (k, n, answer) in rx {
                match answer {
                    Ok(images) => {
                        // A request the budget cut short is not the request its key names.
                        if let Some(c) = self.cache.as_ref().filter(|_| n == requests[k].1) {
                            let plain: Vec<RgbImage> =
                                images.iter().map(|g| g.image.clone()).collect();
                            if let Err(e) = c.put(&requests[k].2, &plain) {
                                first_error.get_or_insert(e);
                            }
                        }
                        arrived(first[k], of, images, &self.counters);
                    }
                    Err(e) => {
                        self.counters.failed += n as usize;
                        first_error.get_or_insert(e);
                    }
                }
            }
        });
        first_error.map_or(Ok(()), Err)
    }

    /// The batch's requests: (seed, images, the cache's key).
    fn requests(
        &self,
        prompt: &str,
        image: &RgbImage,
        editable: &GrayImage,
        count: usize,
        seed: u64,
    ) -> Vec<(u64, u32, String)> {
        let per = self.per_request.max(1) as usize;
        let (png_image, png_mask) = (png(image), png_gray(editable));
        (0..count)
            .step_by(per)
            .enumerate()
            .map(|(k, first)| {
                let n = per.min(count - first) as u32;
                let s = seed.wrapping_add(k as u64);
                let key = cache::key(&[
                    self.generator.service().as_bytes(),
                    self.generator.model().as_bytes(),
                    self.generator.options().as_bytes(),
                    prompt.as_bytes(),
                    &png_image,
                    &png_mask,
                    &n.to_le_bytes(),
                    &s.to_le_bytes(),
                ]);
                (s, n, key)
            })
            .collect()
    }

    fn cached(
        &mut self,
        key: &str,
        image: &RgbImage,
        editable: &GrayImage,
    ) -> Option<Vec<Generated>> {
        let images = self.cache.as_ref()?.get(key)?;
        if images.iter().any(|i| i.dimensions() != image.dimensions()) {
            return None;
        }
        self.counters.cached += images.len();
        Some(
            images
                .into_iter()
                .map(|mut i| Generated {
                    kept_changed: canvas::paste_kept(&mut i, image, editable),
                    image: i,
                    cached: true,
                    seconds: 0.0,
                })
                .collect(),
        )
    }
}

/// Runs the `asked` requests on `concurrency` threads of `scope`, each taking the next
/// request when it is done with one, and sends (request, images asked, answer) to `tx`
/// as each is answered.
#[allow(clippy::too_many_arguments)]
fn ask<'s, 'e>(
    scope: &'s std::thread::Scope<'s, 'e>,
    generator: &'s dyn Generator,
    concurrency: usize,
    (prompt, image, editable): (&'s str, &'s RgbImage, &'s GrayImage),
    requests: &'s [(u64, u32, String)],
    asked: &'s [(usize, u32)],
    start: Instant,
    tx: std::sync::mpsc::Sender<Answered>,
) {
    let one = move |k: usize, n: u32| {
        let job = Job {
            prompt,
            image,
            editable,
            n,
            seed: requests[k].0,
        };
        let images = generator.generate(&job)?;
        if images.len() != n as usize || images.iter().any(|i| i.dimensions() != image.dimensions())
        {
            return Err(ServiceError::malformed(
                generator.service(),
                format!("asked for {n} images, got {}", images.len()),
            ));
        }
        let seconds = start.elapsed().as_secs_f64();
        Ok(images
            .into_iter()
            .map(|mut i| Generated {
                kept_changed: canvas::paste_kept(&mut i, image, editable),
                image: i,
                cached: false,
                seconds,
            })
            .collect())
    };
    let next = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
    for _ in 0..concurrency.clamp(1, asked.len().max(1)) {
        let (tx, next) = (tx.clone(), next.clone());
        scope.spawn(move || {
            loop {
                let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let Some(&(k, n)) = asked.get(i) else { return };
                // A panic in a client is this request's failure, not the run's crash.
                let answer = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| one(k, n)))
                    .unwrap_or_else(|_| {
                        Err(ServiceError::setup(
                            generator.service(),
                            "a request's thread panicked",
                        ))
                    });
                if tx.send((k, n, answer)).is_err() {
                    return;
                }
            }
        });
    }
}

/// PNG bytes of an image.
pub fn png(img: &RgbImage) -> Vec<u8> {
    encode(image::DynamicImage::ImageRgb8(img.clone()))
}

pub fn png_gray(img: &GrayImage) -> Vec<u8> {
    encode(image::DynamicImage::ImageLuma8(img.clone()))
}

pub fn png_rgba(img: &image::RgbaImage) -> Vec<u8> {
    encode(image::DynamicImage::ImageRgba8(img.clone()))
}

fn encode(img: image::DynamicImage) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    // Encoding an image held in memory as PNG has no way to fail but a bug.
    img.write_to(&mut out, image::ImageFormat::Png)
        .expect("PNG encoding of an in-memory image");
    out.into_inner()
}

/// Decodes a service's base64 image, with or without a `data:` prefix.
pub fn decode_image(service: &'static str, b64: &str) -> Result<RgbImage, ServiceError> {
    use base64::Engine;
    let data = b64.rsplit_once(";base64,").map_or(b64, |(_, d)| d);
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(data.trim())
        .map_err(|e| ServiceError::malformed(service, format!("an image is not base64: {e}")))?;
    image::load_from_memory(&bytes)
        .map(|i| i.to_rgb8())
        .map_err(|e| ServiceError::malformed(service, format!("an image does not decode: {e}")))
}

/// Base64 of bytes (what the services' JSON carries).
pub fn base64(bytes: &[u8]) -> String {
    use base64::Engine;
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

//! The OpenAI image-edits client against a local fake of `POST /v1/images/edits` that checks
//! every request as the documented API would, with faults injected.

mod common;

use common::{Fake, Fault, KEY, Request, multipart};
use dallebot_services::openai::{OpenAi, Options};
use dallebot_services::{Counters, Generations, ServiceError};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn images_asked(req: &Request) -> usize {
    let parts = multipart(req.header("content-type").unwrap_or(""), &req.body).unwrap_or_default();
    parts
        .iter()
        .find(|p| p.name == "n")
        .and_then(|p| std::str::from_utf8(&p.data).ok()?.parse().ok())
        .unwrap_or(1)
}

fn fake() -> Fake {
    common::start(
        |req, wrong_size| {
            common::openai_edits(req, wrong_size, &|canvas, editable| {
                common::repaint(canvas, editable)
            })
        },
        images_asked,
    )
}

type Said = Arc<Mutex<Vec<String>>>;

fn generations(
    fake: &Fake,
    timeout: Duration,
    cache: Option<&std::path::Path>,
) -> (Generations, Said) {
    let said: Said = Arc::default();
    let s = said.clone();
    let options = Options {
        model: "gpt-image-1.5".into(),
        size: String::new(),
        quality: "low".into(),
        input_fidelity: "high".into(),
    };
    let mut client = OpenAi::new(
        &format!("{}/v1", fake.url),
        KEY.into(),
        options,
        timeout,
        Arc::new(move |m: &str| s.lock().unwrap().push(m.to_owned())),
    )
    .unwrap();
    // Backoffs short enough for a test; `Retry-After` is still obeyed as the service says.
    client.retry().initial = Duration::from_millis(50);
    let g = Generations {
        cache: cache.map(dallebot_services::cache::Cache::new),
        ..Generations::new(Box::new(client))
    };
    (g, said)
}

fn no_key(text: &str) {
    assert!(!text.contains(KEY), "the key leaked: {text}");
}

#[test]
fn a_batch_comes_back_at_the_camera_size_with_the_kept_pixels_untouched() {
    let fake = fake();
    let (mut g, _) = generations(&fake, Duration::from_secs(30), None);
    let out = common::batch(&mut g, 2).unwrap();
    let (img, editable) = common::scene();
    assert_eq!(out.len(), 2);
    for o in &out {
        assert_eq!(o.image.dimensions(), (320, 240));
        for (u, v, p) in o.image.enumerate_pixels() {
            if editable.get_pixel(u, v).0[0] == 0 {
                assert_eq!(p, img.get_pixel(u, v), "kept pixel ({u},{v})");
            }
        }
        // The disc moved: where it was is table now.
        assert_eq!(o.image.get_pixel(220, 150).0, [150, 150, 150]);
        assert!(!o.cached);
    }
    assert_eq!(fake.seen.lock().unwrap().requests, 2);
    assert!(fake.seen.lock().unwrap().rejections.is_empty());
}

#[test]
fn requests_in_flight_together_take_little_longer_than_one() {
    let fake = fake();
    *fake.latency.lock().unwrap() = Duration::from_secs(2);
    let (mut g, _) = generations(&fake, Duration::from_secs(30), None);
    let t = Instant::now();
    common::batch(&mut g, 1).unwrap();
    let one = t.elapsed().as_secs_f64();
    let t = Instant::now();
    assert_eq!(common::batch(&mut g, 4).unwrap().len(), 4);
    let four = t.elapsed().as_secs_f64();
    assert!(
        four <= 1.3 * one,
        "4 images took {four:.2} s, one {one:.2} s"
    );
}

#[test]
fn each_request_is_handed_on_as_it_is_answered_not_when_the_batch_is() {
    let fake = fake();
    // One request (whichever reaches the fake first) is slow; the others answer at once.
    fake.faults
        .lock()
        .unwrap()
        .push_back(Fault::Delay(Duration::from_secs(3)));
    let (mut g, _) = generations(&fake, Duration::from_secs(30), None);
    let (img, editable) = common::scene();
    let start = Instant::now();
    let mut arrivals = Vec::new();
    g.batch_each(
        "A blue disc.",
        &img,
        &editable,
        4,
        7,
        &mut |first, of, images, _| {
            arrivals.push((first, of, images.len(), start.elapsed()));
        },
    )
    .unwrap();
    assert_eq!(arrivals.len(), 4);
    assert!(arrivals.iter().all(|&(_, of, n, _)| of == 4 && n == 1));
    let mut firsts: Vec<usize> = arrivals.iter().map(|a| a.0).collect();
    firsts.sort();
    assert_eq!(
        firsts,
        [0, 1, 2, 3],
        "each image its own place in the batch"
    );
    // Three were handed on long before the slow one came.
    let (early, late) = (arrivals[2].3, arrivals[3].3);
    assert!(
        early < Duration::from_secs(2) && late >= Duration::from_secs(3),
        "{arrivals:?}"
    );
}

#[test]
fn a_warm_cache_makes_no_request_and_the_budget_holds() {
    let fake = fake();
    let dir = tempfile::tempdir().unwrap();
    let (mut g, _) = generations(&fake, Duration::from_secs(30), Some(dir.path()));
    let first = common::batch(&mut g, 3).unwrap();
    let (mut again, _) = generations(&fake, Duration::from_secs(30), Some(dir.path()));
    let second = common::batch(&mut again, 3).unwrap();
    assert_eq!(fake.seen.lock().unwrap().requests, 3);
    assert_eq!(
        again.counters,
        Counters {
            requested: 0,
            cached: 3,
            failed: 0
        }
    );
    assert!(
        first
            .iter()
            .zip(&second)
            .all(|(a, b)| a.image == b.image && b.cached)
    );

    let (mut capped, _) = generations(&fake, Duration::from_secs(30), None);
    capped.max_images = 5;
    assert_eq!(common::batch(&mut capped, 4).unwrap().len(), 4);
    assert_eq!(
        common::batch(&mut capped, 4).unwrap().len(),
        1,
        "the budget's last image"
    );
    let e = common::batch(&mut capped, 4)
        .err()
        .expect("over the budget");
    assert!(
        matches!(e, ServiceError::Budget { limit: 5, used: 5 }),
        "{e}"
    );
    assert_eq!(
        fake.seen.lock().unwrap().images,
        3 + 5,
        "the fake counted other than the budget"
    );
}

#[test]
fn retry_after_is_waited_for_as_asked() {
    let fake = fake();
    let h = vec![("Retry-After", "1".to_owned())];
    let body = r#"{"error":{"message":"Rate limit reached","type":"requests","param":null,"code":"rate_limit_exceeded"}}"#;
    fake.faults
        .lock()
        .unwrap()
        .push_back(Fault::Status(429, h, body.into()));
    let (mut g, said) = generations(&fake, Duration::from_secs(30), None);
    common::batch(&mut g, 1).unwrap();
    let s = fake.seen.lock().unwrap();
    assert_eq!(s.requests, 2);
    let gap = s.times[1].duration_since(s.times[0]).as_secs_f64();
    assert!(
        (1.0..1.6).contains(&gap),
        "waited {gap:.2} s for Retry-After: 1"
    );
    assert!(said.lock().unwrap().iter().any(|m| m.contains("429")));
}

#[test]
fn server_errors_and_a_reset_are_retried_until_an_answer() {
    let fake = fake();
    let q = &fake.faults;
    q.lock()
        .unwrap()
        .push_back(Fault::Status(500, vec![], "{}".into()));
    q.lock().unwrap().push_back(Fault::Reset);
    q.lock()
        .unwrap()
        .push_back(Fault::Status(503, vec![], "busy".into()));
    let (mut g, _) = generations(&fake, Duration::from_secs(30), None);
    assert_eq!(common::batch(&mut g, 1).unwrap().len(), 1);
    assert_eq!(fake.seen.lock().unwrap().requests, 4);
}

#[test]
fn persistent_server_errors_end_in_an_error_naming_service_and_status() {
    let fake = fake();
    for _ in 0..4 {
        fake.faults
            .lock()
            .unwrap()
            .push_back(Fault::Status(502, vec![], "Bad Gateway".into()));
    }
    let (mut g, _) = generations(&fake, Duration::from_secs(30), None);
    let e = common::batch(&mut g, 1).err().unwrap().to_string();
    assert!(
        e.contains("openai")
            && e.contains("502")
            && e.contains("Bad Gateway")
            && e.contains("4 attempts"),
        "{e}"
    );
    assert_eq!(g.counters.failed, 1);
}

#[test]
fn client_errors_are_not_retried_and_a_refusal_says_so() {
    let fake = fake();
    let refusal = r#"{"error":{"message":"Your request was rejected by the safety system.","type":"image_generation_user_error","param":null,"code":"moderation_blocked"}}"#;
    fake.faults
        .lock()
        .unwrap()
        .push_back(Fault::Status(400, vec![], refusal.into()));
    let (mut g, _) = generations(&fake, Duration::from_secs(30), None);
    let e = common::batch(&mut g, 1).err().unwrap();
    assert!(matches!(e, ServiceError::Refused { .. }), "{e}");
    assert!(e.to_string().contains("safety system"));
    assert_eq!(fake.seen.lock().unwrap().requests, 1);
}

#[test]
fn a_timeout_garbage_and_a_wrong_size_are_clear_errors() {
    let fake = fake();
    fake.faults
        .lock()
        .unwrap()
        .push_back(Fault::Delay(Duration::from_secs(3)));
    let (mut g, _) = generations(&fake, Duration::from_secs(1), None);
    let e = common::batch(&mut g, 1).err().unwrap();
    assert!(matches!(e, ServiceError::Timeout { .. }), "{e}");
    assert_eq!(
        fake.seen.lock().unwrap().requests,
        1,
        "a timed-out generation is not asked again"
    );

    fake.faults.lock().unwrap().push_back(Fault::Garbage);
    let (mut g, _) = generations(&fake, Duration::from_secs(30), None);
    let e = common::batch(&mut g, 1).err().unwrap().to_string();
    assert!(e.contains("openai") && e.contains("does not parse"), "{e}");

    fake.faults.lock().unwrap().push_back(Fault::WrongSize);
    let e = common::batch(&mut g, 1).err().unwrap().to_string();
    assert!(
        e.contains("asked for 1536 x 1024 images, got 512 x 512"),
        "{e}"
    );
}

#[test]
fn the_key_never_shows_even_when_the_service_echoes_it() {
    let fake = fake();
    let echo = format!(
        r#"{{"error":{{"message":"bad key Bearer {KEY}","type":"x","param":null,"code":null}}}}"#
    );
    fake.faults
        .lock()
        .unwrap()
        .push_back(Fault::Status(500, vec![], echo.clone()));
    fake.faults
        .lock()
        .unwrap()
        .push_back(Fault::Status(401, vec![], echo));
    let (mut g, said) = generations(&fake, Duration::from_secs(30), None);
    let e = common::batch(&mut g, 1).err().unwrap();
    no_key(&e.to_string());
    no_key(&format!("{e:?}"));
    for m in said.lock().unwrap().iter() {
        no_key(m);
    }
    assert!(e.to_string().contains("[redacted]"), "{e}");
}

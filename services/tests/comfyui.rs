//! The ComfyUI client against a local fake of its documented routes (`/upload/image`,
//! `/prompt` with validation into `node_errors`, `/history/{id}`, `/view`, and `/ws` on
//! the servers that have it).

mod common;

use common::{Comfy, Fake};
use dallebot_services::comfyui::{ComfyUi, Options, Slots, TEMPLATE};
use dallebot_services::{Generations, ServiceError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A server without `/ws` (as behind a proxy that does not pass WebSockets), or with it.
fn server(events: bool) -> (Fake, Arc<Mutex<Comfy>>) {
    let state = Arc::new(Mutex::new(Comfy::default()));
    let (s, e) = (state.clone(), state.clone());
    let upgrade: Option<Arc<common::Upgrade>> = events.then(|| {
        Arc::new(move |req: &common::Request, stream| common::comfyui_events(req, stream, &e))
            as Arc<common::Upgrade>
    });
    let fake = common::start_with(
        move |req, wrong| {
            common::comfyui(req, wrong, &s, &|canvas, editable| {
                common::repaint(canvas, editable)
            })
        },
        |_| 0,
        upgrade,
    );
    (fake, state)
}

fn fake() -> (Fake, Arc<Mutex<Comfy>>) {
    server(false)
}

/// What the client told the terminal.
type Said = Arc<Mutex<Vec<String>>>;

fn generations(fake: &Fake, checkpoint: &str) -> Result<Generations, ServiceError> {
    generations_saying(fake, checkpoint, Said::default())
}

fn generations_saying(
    fake: &Fake,
    checkpoint: &str,
    said: Said,
) -> Result<Generations, ServiceError> {
    let options = Options {
        checkpoint: checkpoint.into(),
        steps: 20,
        cfg: 7.0,
        sampler: "euler".into(),
        scheduler: "normal".into(),
        denoise: 1.0,
        negative_prompt: "blurry".into(),
        workflow: serde_json::from_str(TEMPLATE).unwrap(),
        slots: Slots::default(),
    };
    let mut client = ComfyUi::new(
        &fake.url,
        options,
        Duration::from_secs(30),
        Arc::new(move |m: &str| said.lock().unwrap().push(m.to_owned())),
    )?;
    client.poll = Duration::from_millis(20);
    client.retry().initial = Duration::from_millis(50);
    Ok(Generations {
        per_request: 2,
        concurrency: 2,
        ..Generations::new(Box::new(client))
    })
}

/// The images of a batch: the kept pixels unchanged, the disc moved.
fn check(out: &[dallebot_services::Generated]) {
    let (img, editable) = common::scene();
    for o in out {
        for (u, v, p) in o.image.enumerate_pixels() {
            if editable.get_pixel(u, v).0[0] == 0 {
                assert_eq!(p, img.get_pixel(u, v));
            }
        }
        assert_eq!(
            o.image.get_pixel(220, 150).0,
            [150, 150, 150],
            "the disc moved"
        );
    }
}

#[test]
fn without_ws_the_history_is_polled_and_the_images_come_back() {
    let (fake, state) = fake();
    let said = Said::default();
    let mut g = generations_saying(&fake, "sd15-inpainting.safetensors", said.clone()).unwrap();
    let out = common::batch(&mut g, 3).unwrap();
    assert_eq!(out.len(), 3);
    check(&out);
    let said = said.lock().unwrap();
    let notices = said
        .iter()
        .filter(|m| m.contains("no /ws event stream"))
        .count();
    assert_eq!(notices, 1, "said once: {said:?}");
    assert!(said.iter().all(|m| !m.contains("step")), "{said:?}");
    let st = state.lock().unwrap();
    assert_eq!(st.history_asked.len(), 2, "two requests of 2 + 1 images");
    assert!(st.history_asked_each(|n| n >= 2), "{:?}", st.history_asked);
    assert!(
        fake.seen.lock().unwrap().rejections.is_empty(),
        "{:?}",
        fake.seen.lock().unwrap().rejections
    );
}

#[test]
fn a_validation_failure_names_the_node_and_the_value() {
    let (fake, _) = fake();
    let mut g = generations(&fake, "nope.safetensors").unwrap();
    let e = common::batch(&mut g, 1).err().unwrap().to_string();
    assert!(
        e.contains("node 1 (CheckpointLoaderSimple)")
            && e.contains("ckpt_name: 'nope.safetensors' not in"),
        "{e}"
    );
}

#[test]
fn an_execution_error_names_the_node_and_the_exception() {
    for events in [false, true] {
        let (fake, state) = server(events);
        state.lock().unwrap().fail_at =
            Some(("7".into(), "KSampler".into(), "CUDA out of memory".into()));
        let mut g = generations(&fake, "sd15-inpainting.safetensors").unwrap();
        let e = common::batch(&mut g, 1).err().unwrap().to_string();
        assert!(
            e.contains("node 7 (KSampler)") && e.contains("CUDA out of memory"),
            "{e}"
        );
        // Over `/ws` the error comes with the events: the history is never asked.
        assert_eq!(state.lock().unwrap().history_asked.is_empty(), events);
    }
}

#[test]
fn a_wrong_size_is_refused() {
    let (fake, _) = fake();
    fake.faults
        .lock()
        .unwrap()
        .push_back(common::Fault::WrongSize);
    fake.faults
        .lock()
        .unwrap()
        .push_back(common::Fault::WrongSize);
    let mut g = generations(&fake, "sd15-inpainting.safetensors").unwrap();
    let e = common::batch(&mut g, 1).err().unwrap().to_string();
    assert!(e.contains("got 64 x 64"), "{e}");
}

#[test]
fn with_ws_a_run_is_followed_step_by_step_and_the_history_asked_once() {
    let (fake, state) = server(true);
    let said = Said::default();
    let mut g = generations_saying(&fake, "sd15-inpainting.safetensors", said.clone()).unwrap();
    let out = common::batch(&mut g, 3).unwrap();
    check(&out);
    let said = said.lock().unwrap();
    assert!(said.iter().all(|m| !m.contains("/ws")), "{said:?}");
    for end in ["step 1 of 20", "step 20 of 20"] {
        assert_eq!(
            said.iter().filter(|m| m.ends_with(end)).count(),
            2,
            "{said:?}"
        );
    }
    let st = state.lock().unwrap();
    assert_eq!(st.history_asked.len(), 2);
    assert!(st.history_asked_each(|n| n == 1), "{:?}", st.history_asked);
    assert_eq!(st.sockets.len(), 2, "each request its own client id");
    assert!(fake.seen.lock().unwrap().rejections.is_empty());
}

#[test]
fn a_stream_that_breaks_mid_run_leaves_the_run_to_polling() {
    let (fake, state) = server(true);
    state.lock().unwrap().drop_streams = true;
    let said = Said::default();
    let mut g = generations_saying(&fake, "sd15-inpainting.safetensors", said.clone()).unwrap();
    check(&common::batch(&mut g, 1).unwrap());
    let said = said.lock().unwrap();
    assert!(
        said.iter()
            .any(|m| m.contains("/ws broke") && m.contains("polling /history")),
        "{said:?}"
    );
    assert!(state.lock().unwrap().history_asked_each(|n| n >= 2));
}

//! The learned backends on the real models that ship in `models/` and a real photograph.
//! They need the ONNX Runtime library (tools/setup installs it): without it these tests say
//! so and pass, unless DALLEBOT_REQUIRE_ONNX is set (tools/test sets it where tools/setup
//! installs the runtime), when a missing runtime fails them.

use dallebot_operators::detect::{self, DetectParams, NanoDet};
use dallebot_operators::models::{Models, ModelsError};
use dallebot_operators::onnx::{Model, OnnxError, Threads};
use std::path::{Path, PathBuf};

mod common;
use common::runtime;

fn models_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../models")
}

fn coffee() -> image::RgbImage {
    image::open(Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/coffee.png"))
        .unwrap()
        .to_rgb8()
}

#[test]
fn nanodet_finds_the_cup_of_coffee() {
    if !runtime() {
        return;
    }
    let models = Models::open(&models_dir()).unwrap();
    let mut det = NanoDet::load(&models, Threads::default()).unwrap();
    let img = coffee();
    let found = det.detect(&img, &DetectParams::default()).unwrap();
    let best = found[0];
    assert_eq!(detect::COCO[best.class], "cup", "{found:?}");
    assert!(best.score > 0.4, "{best:?}");
    // The box a reference decoding of the same model gave on this photo (600 x 400).
    let reference = detect::Detection {
        x0: 140.1,
        y0: 10.5,
        x1: 426.6,
        y1: 398.5,
        score: 0.52,
        class: 41,
    };
    assert!(best.iou(&reference) > 0.85, "{best:?}");
    // The same image again through the reused buffers gives the same proposals.
    assert_eq!(det.detect(&img, &DetectParams::default()).unwrap(), found);
}

#[test]
fn a_model_that_breaks_its_contract_is_refused_naming_what() {
    if !runtime() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let real = Models::open(&models_dir()).unwrap();
    let entry = real.entry("mobilenet-v2-imagenet").unwrap();
    std::fs::create_dir_all(dir.path().join("embedder")).unwrap();
    std::fs::copy(real.verified(entry).unwrap(), dir.path().join(&entry.file)).unwrap();
    let manifest = std::fs::read_to_string(models_dir().join("models.json"))
        .unwrap()
        .replace(
            r#""name": "input", "dtype""#,
            r#""name": "pixels", "dtype""#,
        );
    std::fs::write(dir.path().join("models.json"), manifest).unwrap();
    let models = Models::open(dir.path()).unwrap();
    let err = Model::load(&models, "mobilenet-v2-imagenet", Threads::default()).unwrap_err();
    assert!(matches!(err, OnnxError::Contract { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("no input `pixels`") && text.contains("`input`"),
        "{text}"
    );

    // Not an ONNX file at all, with a manifest that knows its hash: ONNX Runtime's refusal,
    // naming the file.
    use sha2::Digest;
    let junk = b"not a model";
    let sha: String = sha2::Sha256::digest(junk)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    std::fs::write(dir.path().join(&entry.file), junk).unwrap();
    let manifest = std::fs::read_to_string(models_dir().join("models.json"))
        .unwrap()
        .replace(&entry.sha256, &sha);
    std::fs::write(dir.path().join("models.json"), manifest).unwrap();
    let models = Models::open(dir.path()).unwrap();
    let err = Model::load(&models, "mobilenet-v2-imagenet", Threads::default()).unwrap_err();
    assert!(matches!(err, OnnxError::Load { .. }), "{err}");
    assert!(
        err.to_string().contains("mobilenet_v2_imagenet.onnx"),
        "{err}"
    );
}

#[test]
fn a_model_loaded_again_while_it_lives_shares_its_session_and_its_contract_is_checked() {
    if !runtime() {
        return;
    }
    let models = Models::open(&models_dir()).unwrap();
    let name = "mobilenet-v2-imagenet";
    let first = Model::load(&models, name, Threads::default()).unwrap();
    let again = Model::load(&models, name, Threads::default()).unwrap();
    assert!(again.shares_session_with(&first));
    // Another way of using the CPU is another session.
    let one_thread = Threads {
        intra: 1,
        ..Threads::default()
    };
    let other = Model::load(&models, name, one_thread).unwrap();
    assert!(!other.shares_session_with(&first));

    // A manifest whose ports the live session does not have is refused all the same.
    let mut renamed = Models::open(&models_dir()).unwrap();
    let entry = renamed
        .manifest
        .models
        .iter_mut()
        .find(|e| e.name == name)
        .unwrap();
    entry.inputs[0].name = "pixels".into();
    let err = Model::load(&renamed, name, Threads::default()).unwrap_err();
    assert!(matches!(err, OnnxError::Contract { .. }), "{err}");

    // Two nodes loading one model at once build one session.
    let two_threads = Threads {
        intra: 2,
        ..Threads::default()
    };
    let (a, b) = std::thread::scope(|s| {
        let load = || s.spawn(|| Model::load(&models, name, two_threads).unwrap());
        let (a, b) = (load(), load());
        (a.join().unwrap(), b.join().unwrap())
    });
    assert!(a.shares_session_with(&b));

    // Once no node holds its session, the file is verified again: altered, it is refused.
    let dir = tempfile::tempdir().unwrap();
    let entry = models.entry(name).unwrap();
    std::fs::create_dir_all(dir.path().join("embedder")).unwrap();
    std::fs::copy(
        models.verified(entry).unwrap(),
        dir.path().join(&entry.file),
    )
    .unwrap();
    std::fs::copy(
        models_dir().join("models.json"),
        dir.path().join("models.json"),
    )
    .unwrap();
    let copied = Models::open(dir.path()).unwrap();
    drop(Model::load(&copied, name, Threads::default()).unwrap());
    let mut bytes = std::fs::read(dir.path().join(&entry.file)).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(dir.path().join(&entry.file), bytes).unwrap();
    let err = Model::load(&copied, name, Threads::default()).unwrap_err();
    assert!(
        matches!(err, OnnxError::Models(ModelsError::Altered { .. })),
        "{err}"
    );
}

#[test]
fn mobilenet_names_the_coffee_and_embeds_a_mirror_near_itself() {
    use dallebot_operators::describe::cosine;
    use dallebot_operators::embed::MobileNet;
    if !runtime() {
        return;
    }
    let models = Models::open(&models_dir()).unwrap();
    let mut net = MobileNet::load(&models, Threads::default()).unwrap();
    let img = coffee();
    let a = net.analyse(&img).unwrap();
    let top: Vec<&str> = net.top(&a, 3).iter().map(|(n, _)| *n).collect();
    assert_eq!(top[0], "espresso", "{top:?}");
    assert!(top.contains(&"cup"), "{top:?}");
    assert_eq!(
        (a.embedding.len(), a.grid, a.features.len()),
        (1280, 7, 1280 * 49)
    );
    let mirror = net
        .analyse(&image::imageops::flip_horizontal(&img))
        .unwrap();
    let cup = net
        .analyse(&image::imageops::crop_imm(&img, 140, 10, 287, 388).to_image())
        .unwrap();
    // A reference run of the same model: 0.98 for the mirror, 0.90 for the cup's crop.
    assert!(cosine(&a.embedding, &mirror.embedding) > 0.95);
    let crop = cosine(&a.embedding, &cup.embedding);
    assert!(crop > 0.8 && crop < 0.97, "{crop}");
}

#[test]
fn the_coffee_is_a_cup_by_the_learned_nouns() {
    use dallebot_operators::embed::MobileNet;
    use dallebot_operators::vocabulary::{self, Evidence, NounParams};
    if !runtime() {
        return;
    }
    let models = Models::open(&models_dir()).unwrap();
    let mut net = MobileNet::load(&models, Threads::default()).unwrap();
    let img = coffee();
    let cup = image::imageops::crop_imm(&img, 140, 10, 287, 388).to_image();
    let a = net.analyse(&cup).unwrap();
    let e = Evidence {
        logits: &a.logits,
        imagenet: &net.class_names,
        coco: Some((41, 0.52)),
        mask: None,
    };
    let (noun, confidence) = vocabulary::noun(&e, &NounParams::default());
    assert_eq!(noun, "cup");
    assert!(confidence > 0.5, "{confidence}");
}

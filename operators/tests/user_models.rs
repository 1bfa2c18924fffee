//! A user's own models, on small ONNX graphs these tests write themselves (no such weights
//! ship anywhere): an instance-segmentation model through the `Segmenter` seam, whose masks
//! are the image's brightest channel, so a white square on black must come back as that
//! square; and an image encoder (a CLIP image tower's place), whose embedding is the crop's
//! mean colour.

use dallebot_operators::instance::InstanceNet;
use dallebot_operators::models::Models;
use dallebot_operators::onnx::OnnxError;
use dallebot_operators::segmenter::Segmenter;
use image::{Rgb, RgbImage};
use sha2::{Digest, Sha256};

mod common;
use common::runtime;

/// Protocol-buffer writing, enough for an ONNX model.
#[derive(Default)]
struct Pb(Vec<u8>);

impl Pb {
    fn varint(&mut self, mut v: u64) -> &mut Self {
        loop {
            let b = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                self.0.push(b);
                return self;
            }
            self.0.push(b | 0x80);
        }
    }
    fn int(&mut self, field: u64, v: i64) -> &mut Self {
        self.varint(field << 3).varint(v as u64)
    }
    fn bytes(&mut self, field: u64, b: &[u8]) -> &mut Self {
        self.varint((field << 3) | 2).varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    fn text(&mut self, field: u64, s: &str) -> &mut Self {
        self.bytes(field, s.as_bytes())
    }
    fn msg(&mut self, field: u64, m: &Pb) -> &mut Self {
        self.bytes(field, &m.0)
    }
}

/// ValueInfoProto of a float tensor; `None` dimensions are named (open).
fn value_info(name: &str, dims: &[Option<i64>]) -> Pb {
    let mut shape = Pb::default();
    for (k, d) in dims.iter().enumerate() {
        let mut dim = Pb::default();
        match d {
            Some(v) => dim.int(1, *v),
            None => dim.text(2, &format!("d{k}")),
        };
        shape.msg(1, &dim);
    }
    let mut tensor = Pb::default();
    tensor.int(1, 1).msg(2, &shape);
    let mut ty = Pb::default();
    ty.msg(1, &tensor);
    let mut vi = Pb::default();
    vi.text(1, name).msg(2, &ty);
    vi
}

fn initializer(name: &str, dims: &[i64], values: &[f32]) -> Pb {
    let mut t = Pb::default();
    for d in dims {
        t.int(1, *d);
    }
    let raw: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    t.int(2, 1).text(8, name).bytes(9, &raw);
    t
}

fn node(op: &str, inputs: &[&str], output: &str, attribute: Option<Pb>) -> Pb {
    let mut n = Pb::default();
    for i in inputs {
        n.text(1, i);
    }
    n.text(2, output).text(3, output).text(4, op);
    if let Some(a) = attribute {
        n.msg(5, &a);
    }
    n
}

/// A ModelProto of `graph` (IR 7, opset 13).
fn model_of(graph: &Pb) -> Vec<u8> {
    let mut opset = Pb::default();
    opset.text(1, "").int(2, 13);
    let mut m = Pb::default();
    m.int(1, 7)
        .text(2, "dallebot-test")
        .msg(7, graph)
        .msg(8, &opset);
    m.0
}

/// The model: masks = ReduceMax(image over channels), one box and one score as constants.
fn model(side: i64) -> Vec<u8> {
    let mut axes = Pb::default();
    axes.text(1, "axes").int(8, 1).int(20, 7);
    let mut keep = Pb::default();
    keep.text(1, "keepdims").int(3, 1).int(20, 2);
    let mut reduce = node("ReduceMax", &["image"], "masks", Some(axes));
    reduce.msg(5, &keep);
    let mut graph = Pb::default();
    graph
        .msg(1, &reduce)
        .msg(1, &node("Identity", &["box_values"], "boxes", None))
        .msg(1, &node("Identity", &["score_values"], "scores", None))
        .text(2, "brightest-channel")
        .msg(
            5,
            &initializer("box_values", &[1, 4], &[8.0, 8.0, 40.0, 40.0]),
        )
        .msg(5, &initializer("score_values", &[1], &[0.9]))
        .msg(
            11,
            &value_info("image", &[Some(1), Some(3), Some(side), Some(side)]),
        )
        .msg(12, &value_info("boxes", &[None, Some(4)]))
        .msg(12, &value_info("scores", &[None]))
        .msg(
            12,
            &value_info("masks", &[None, Some(1), Some(side), Some(side)]),
        );
    model_of(&graph)
}

/// The manifest entry of a model written by the test.
fn entry(name: &str, file: &str, bytes: &[u8], input: &str, outputs: &str) -> String {
    let sha = format!("{:x}", Sha256::digest(bytes));
    format!(
        r#"{{"name": "{name}", "file": "{file}", "sha256": "{sha}",
        "licence": "MIT", "source": "written by the test",
        "inputs": [{{"name": "image", "dtype": "f32", "shape": {input}}}],
        "outputs": {outputs}}}"#
    )
}

/// A models folder holding the segmentation model `my-seg`, with the manifest's `outputs`
/// as given.
fn folder(bytes: &[u8], outputs: &str) -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("seg.onnx"), bytes).unwrap();
    let e = entry("my-seg", "seg.onnx", bytes, "[1, 3, 64, 64]", outputs);
    let manifest = format!(r#"{{"format": 1, "models": [{e}]}}"#);
    std::fs::write(dir.path().join("models.json"), manifest).unwrap();
    dir
}

const OUTPUTS: &str = r#"[{"name": "boxes", "dtype": "f32", "shape": [null, 4]},
    {"name": "scores", "dtype": "f32", "shape": [null]},
    {"name": "masks", "dtype": "f32", "shape": [null, 1, 64, 64]}]"#;

#[test]
fn a_users_instance_model_segments_through_the_seam() {
    if !runtime() {
        return;
    }
    let dir = folder(&model(64), OUTPUTS);
    let models = Models::open(dir.path()).unwrap();
    let net = InstanceNet::load(&models, "my-seg", Default::default()).unwrap();
    // A 128 x 96 image: the model sees it at 64 x 64, the masks come back at 128 x 96.
    let img = RgbImage::from_fn(128, 96, |u, v| {
        if (32..80).contains(&u) && (24..60).contains(&v) {
            Rgb([250, 250, 250])
        } else {
            Rgb([0, 0, 0])
        }
    });
    let seg = net.segment(&img).unwrap();
    assert_eq!(seg.objects.len(), 1);
    let truth = dallebot_types::Mask::from_box(32, 24, 48, 36, |_, _| true);
    let iou = seg.objects[0].mask.iou(&truth);
    assert!(iou > 0.9, "IoU {iou}");
    assert_eq!(net.backend(), "onnx");
    // Nothing bright: the instance's mask is empty and no object comes back.
    let dark = RgbImage::new(128, 96);
    assert!(net.segment(&dark).unwrap().objects.is_empty());
}

#[test]
fn a_model_that_breaks_the_instance_contract_is_refused_by_name() {
    if !runtime() {
        return;
    }
    // The manifest claims masks of another size than the graph gives.
    let wrong = OUTPUTS.replace("[null, 1, 64, 64]", "[null, 1, 32, 32]");
    let dir = folder(&model(64), &wrong);
    let err = InstanceNet::load(
        &Models::open(dir.path()).unwrap(),
        "my-seg",
        Default::default(),
    )
    .unwrap_err();
    assert!(matches!(err, OnnxError::Contract { .. }), "{err}");
    assert!(err.to_string().contains("`masks`"), "{err}");
    // Outputs in another order than boxes, scores, masks.
    let reordered = r#"[{"name": "masks", "dtype": "f32", "shape": [null, 1, 64, 64]},
        {"name": "scores", "dtype": "f32", "shape": [null]},
        {"name": "boxes", "dtype": "f32", "shape": [null, 4]}]"#;
    let dir = folder(&model(64), reordered);
    let err = InstanceNet::load(
        &Models::open(dir.path()).unwrap(),
        "my-seg",
        Default::default(),
    )
    .unwrap_err();
    assert!(err.to_string().contains("in this order"), "{err}");
}

/// The image encoder: embedding = the input's mean per channel (GlobalAveragePool, Flatten).
fn encoder(side: i64) -> Vec<u8> {
    let mut axis = Pb::default();
    axis.text(1, "axis").int(3, 1).int(20, 2);
    let mut graph = Pb::default();
    graph
        .msg(1, &node("GlobalAveragePool", &["image"], "pooled", None))
        .msg(1, &node("Flatten", &["pooled"], "embedding", Some(axis)))
        .text(2, "mean-colour")
        .msg(
            11,
            &value_info("image", &[Some(1), Some(3), Some(side), Some(side)]),
        )
        .msg(12, &value_info("embedding", &[Some(1), Some(3)]));
    model_of(&graph)
}

#[test]
fn a_users_image_encoder_gives_the_embeddings() {
    use dallebot_operators::nodes::describer_with;
    if !runtime() {
        return;
    }
    // The shipped models (MobileNetV2 still names the objects) and the encoder beside them.
    let dir = tempfile::tempdir().unwrap();
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
    for rel in [
        "embedder/mobilenet_v2_imagenet.onnx",
        "embedder/imagenet_classes.txt",
    ] {
        std::fs::create_dir_all(dir.path().join("embedder")).unwrap();
        std::fs::copy(shipped.join(rel), dir.path().join(rel)).unwrap();
    }
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(shipped.join("models.json")).unwrap())
            .unwrap();
    let bytes = encoder(32);
    std::fs::write(dir.path().join("clip.onnx"), &bytes).unwrap();
    let outputs = r#"[{"name": "embedding", "dtype": "f32", "shape": [1, 3]}]"#;
    let mine = entry("my-clip", "clip.onnx", &bytes, "[1, 3, 32, 32]", outputs);
    let models = manifest["models"].as_array().unwrap();
    let mobilenet = models
        .iter()
        .find(|m| m["name"] == "mobilenet-v2-imagenet")
        .unwrap();
    let text = format!(
        r#"{{"format": 1, "models": [{mobilenet}, {mine}], "data": {}}}"#,
        manifest["data"]
    );
    std::fs::write(dir.path().join("models.json"), text).unwrap();
    let folder = dir.path().to_str().unwrap();

    let d = describer_with("onnx", folder, "my-clip").unwrap();
    let red = RgbImage::from_pixel(40, 40, Rgb([230, 20, 20]));
    let blue = RgbImage::from_pixel(40, 40, Rgb([20, 20, 230]));
    let all = dallebot_types::Mask::from_box(0, 0, 40, 40, |_, _| true);
    let (r, b) = (
        d.describe(&red, &all).unwrap(),
        d.describe(&blue, &all).unwrap(),
    );
    assert_eq!(
        r.embedding.len(),
        3,
        "the encoder's embedding, not MobileNetV2's 1280"
    );
    // CLIP-normalised red: the first channel high, the others low.
    assert!(
        r.embedding[0] > 0.5 && r.embedding[2] < 0.0,
        "{:?}",
        r.embedding
    );
    assert!(dallebot_operators::describe::cosine(&r.embedding, &b.embedding) < 0.0);
    // An encoder name the manifest lacks, and one that is not an encoder, are refused.
    let err = describer_with("onnx", folder, "no-such").err().unwrap();
    assert!(err.contains("no-such") && err.contains("my-clip"), "{err}");
    let err = describer_with("classical", folder, "my-clip")
        .err()
        .unwrap();
    assert!(err.contains("needs the `onnx` describer"), "{err}");
}

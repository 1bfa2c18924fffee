//! What is rated: a folder of scenes, one folder each, holding one image per method named by
//! the method (`dining-1/dall-e-bot.png`, `dining-1/geometric.jpg`). Raters see the images
//! by opaque ids, each in an order of their own.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use std::path::{Path, PathBuf};

/// One image to rate.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Item {
    pub scene: String,
    pub method: String,
    pub path: PathBuf,
    /// What the page calls it: nothing in it names the scene or the method.
    pub id: String,
    pub content_type: &'static str,
}

#[derive(Debug, thiserror::Error)]
pub enum ItemsError {
    #[error("cannot read `{path}`: {reason}")]
    Read { path: String, reason: String },
    #[error(
        "`{path}`: `{name}` may hold only letters, digits, `.`, `_` and `-` (it names a scene or a method in URLs and in the database); rename it"
    )]
    BadName { path: String, name: String },
    #[error(
        "`{path}` is not a PNG, JPEG or WebP image (by its content); leave only the arrangements' images in the scene folders"
    )]
    NotAnImage { path: String },
    #[error("`{path}` is {size} bytes, more than the {MAX_IMAGE_BYTES} an image to rate may have")]
    TooLarge { path: String, size: u64 },
    #[error("`{path}` holds no scene folder with images; lay them out as SCENE/METHOD.png")]
    Empty { path: String },
    #[error("`{path}` holds more than {MAX_ITEMS} images to rate")]
    TooMany { path: String },
}

/// The most images one study may show, and the largest image.
pub const MAX_ITEMS: usize = 10_000;
pub const MAX_IMAGE_BYTES: u64 = 32 << 20;

/// The images under `dir`, sorted by scene and method.
pub fn scan(dir: &Path) -> Result<Vec<Item>, ItemsError> {
    let read = |p: &Path, e: std::io::Error| ItemsError::Read {
        path: p.display().to_string(),
        reason: e.to_string(),
    };
    let mut scenes: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| read(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_dir())
        .collect();
    scenes.sort();
    let mut items = Vec::new();
    for scene_dir in scenes {
        let scene = name(&scene_dir)?;
        let mut files: Vec<PathBuf> = std::fs::read_dir(&scene_dir)
            .map_err(|e| read(&scene_dir, e))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .collect();
        files.sort();
        for path in files {
            let method = match path.file_stem() {
                Some(_) => name(&path.with_extension(""))?,
                None => continue,
            };
            let content_type = image_type(&path)?;
            items.push(Item {
                id: item_id(&scene, &method),
                scene: scene.clone(),
                method,
                path,
                content_type,
            });
            if items.len() > MAX_ITEMS {
                return Err(ItemsError::TooMany {
                    path: dir.display().to_string(),
                });
            }
        }
    }
    if items.is_empty() {
        return Err(ItemsError::Empty {
            path: dir.display().to_string(),
        });
    }
    Ok(items)
}

/// The last component of `p` if it is a safe name.
fn name(p: &Path) -> Result<String, ItemsError> {
    let n = p
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ok = !n.is_empty()
        && n.len() <= 100
        && n.bytes()
            .all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b));
    if ok {
        Ok(n)
    } else {
        Err(ItemsError::BadName {
            path: p.display().to_string(),
            name: n,
        })
    }
}

/// The image's type from its first bytes, after checking its size.
fn image_type(path: &Path) -> Result<&'static str, ItemsError> {
    use std::io::Read;
    let shown = path.display().to_string();
    let fail = |e: std::io::Error| ItemsError::Read {
        path: shown.clone(),
        reason: e.to_string(),
    };
    let size = std::fs::metadata(path).map_err(fail)?.len();
    if size > MAX_IMAGE_BYTES {
        return Err(ItemsError::TooLarge { path: shown, size });
    }
    let mut head = [0u8; 12];
    let n = std::fs::File::open(path)
        .and_then(|mut f| f.read(&mut head))
        .map_err(fail)?;
    let head = &head[..n];
    if head.starts_with(b"\x89PNG\r\n\x1a\n") {
        Ok("image/png")
    } else if head.starts_with(&[0xff, 0xd8, 0xff]) {
        Ok("image/jpeg")
    } else if head.len() == 12 && &head[..4] == b"RIFF" && &head[8..12] == b"WEBP" {
        Ok("image/webp")
    } else {
        Err(ItemsError::NotAnImage { path: shown })
    }
}

/// An id that says nothing of the scene or method a rater could read.
fn item_id(scene: &str, method: &str) -> String {
    let h = blake3::hash(format!("dallebot-study\0{scene}\0{method}").as_bytes());
    h.to_hex()[..16].to_owned()
}

/// The order in which `rater` sees the items: a shuffle seeded by the rater's id, so that
/// a reloaded page or a restarted server continues it.
pub fn order(items: &[Item], rater: &str) -> Vec<usize> {
    let seed = blake3::hash(rater.as_bytes());
    let mut rng = rand_chacha::ChaCha8Rng::from_seed(*seed.as_bytes());
    let mut order: Vec<usize> = (0..items.len()).collect();
    order.shuffle(&mut rng);
    order
}

#[cfg(test)]
mod tests {
    use super::*;

    const PNG: &[u8] = b"\x89PNG\r\n\x1a\n0000";

    fn folder(files: &[(&str, &[u8])]) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for (path, bytes) in files {
            let p = dir.path().join(path);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, bytes).unwrap();
        }
        dir
    }

    #[test]
    fn scenes_and_methods_come_from_folders_and_file_names() {
        let dir = folder(&[
            ("fruit-1/geometric.png", PNG),
            ("dining-1/dall-e-bot.png", PNG),
            ("dining-1/geometric.jpg", &[0xff, 0xd8, 0xff, 0xe0]),
        ]);
        let items = scan(dir.path()).unwrap();
        let names: Vec<(&str, &str, &str)> = items
            .iter()
            .map(|i| (i.scene.as_str(), i.method.as_str(), i.content_type))
            .collect();
        assert_eq!(
            names,
            [
                ("dining-1", "dall-e-bot", "image/png"),
                ("dining-1", "geometric", "image/jpeg"),
                ("fruit-1", "geometric", "image/png")
            ]
        );
        // Ids are distinct and say nothing of the method.
        assert_ne!(items[0].id, items[1].id);
        assert!(
            items
                .iter()
                .all(|i| !i.id.contains("geometric") && i.id.len() == 16)
        );
    }

    #[test]
    fn each_rater_has_an_order_of_their_own_that_a_restart_keeps() {
        let files: Vec<(String, &[u8])> = (0..12).map(|k| (format!("s-{k}/m.png"), PNG)).collect();
        let files: Vec<(&str, &[u8])> = files.iter().map(|(p, b)| (p.as_str(), *b)).collect();
        let dir = folder(&files);
        let items = scan(dir.path()).unwrap();
        let a = order(&items, "rater-a");
        assert_eq!(a, order(&items, "rater-a"));
        assert_ne!(a, order(&items, "rater-b"));
        let mut sorted = a.clone();
        sorted.sort();
        assert_eq!(sorted, (0..12).collect::<Vec<_>>());
    }

    #[test]
    fn what_cannot_be_shown_is_refused_naming_the_file() {
        let e = scan(folder(&[("dining 1/a.png", PNG)]).path()).unwrap_err();
        assert!(
            e.to_string().contains("dining 1") && e.to_string().contains("rename"),
            "{e}"
        );
        let e = scan(folder(&[("d/a.png", b"<html>")]).path()).unwrap_err();
        assert!(
            e.to_string().contains("a.png") && e.to_string().contains("not a PNG"),
            "{e}"
        );
        let e = scan(folder(&[("loose.png", PNG)]).path()).unwrap_err();
        assert!(e.to_string().contains("no scene folder"), "{e}");
    }
}

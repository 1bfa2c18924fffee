//! Plain nouns for what a learned model saw on a table: ImageNet's classes (MobileNetV2's
//! logits) and COCO's (the detector's hint) mapped to the words a person uses for tabletop
//! things, with a confidence, and "object" when nothing is confident, so that a prompt never
//! names a thing wrongly with confidence.

use crate::detect::COCO;
use dallebot_types::Mask;

/// The noun used when nothing is confident.
pub const UNKNOWN: &str = "object";

/// ImageNet classes that are tabletop things, and their plain noun. A drink or a dish is
/// named by what holds it (an espresso stands in a cup).
pub const IMAGENET: &[(&str, &str)] = &[
    ("coffee mug", "mug"),
    ("cup", "cup"),
    ("espresso", "cup"),
    ("eggnog", "cup"),
    ("beer glass", "glass"),
    ("goblet", "glass"),
    ("red wine", "glass"),
    ("measuring cup", "cup"),
    ("plate", "plate"),
    ("soup bowl", "bowl"),
    ("mixing bowl", "bowl"),
    ("consomme", "bowl"),
    ("guacamole", "bowl"),
    ("hot pot", "bowl"),
    ("trifle", "bowl"),
    ("ice cream", "bowl"),
    ("mashed potato", "bowl"),
    ("carbonara", "plate"),
    ("Petri dish", "dish"),
    ("wooden spoon", "spoon"),
    ("ladle", "spoon"),
    ("spatula", "spatula"),
    ("cleaver", "knife"),
    ("letter opener", "knife"),
    ("corkscrew", "corkscrew"),
    ("can opener", "can opener"),
    ("strainer", "strainer"),
    ("frying pan", "pan"),
    ("wok", "pan"),
    ("Dutch oven", "pot"),
    ("pot", "pot"),
    ("caldron", "pot"),
    ("Crock Pot", "pot"),
    ("teapot", "teapot"),
    ("coffeepot", "coffee pot"),
    ("pitcher", "jug"),
    ("water jug", "jug"),
    ("whiskey jug", "jug"),
    ("beer bottle", "bottle"),
    ("wine bottle", "bottle"),
    ("pop bottle", "bottle"),
    ("water bottle", "bottle"),
    ("pill bottle", "bottle"),
    ("beaker", "glass"),
    ("vase", "vase"),
    ("saltshaker", "salt shaker"),
    ("tray", "tray"),
    ("plate rack", "rack"),
    ("cocktail shaker", "shaker"),
    ("milk can", "can"),
    ("carton", "carton"),
    ("packet", "packet"),
    ("envelope", "envelope"),
    ("notebook", "notebook"),
    ("binder", "folder"),
    ("book jacket", "book"),
    ("comic book", "book"),
    ("menu", "menu"),
    ("crossword puzzle", "newspaper"),
    ("ballpoint", "pen"),
    ("fountain pen", "pen"),
    ("quill", "pen"),
    ("pencil box", "pencil case"),
    ("pencil sharpener", "sharpener"),
    ("rubber eraser", "eraser"),
    ("rule", "ruler"),
    ("paintbrush", "brush"),
    ("computer keyboard", "keyboard"),
    ("typewriter keyboard", "keyboard"),
    ("space bar", "keyboard"),
    ("mouse", "mouse"),
    ("laptop", "laptop"),
    ("hand-held computer", "phone"),
    ("cellular telephone", "phone"),
    ("dial telephone", "phone"),
    ("iPod", "music player"),
    ("remote control", "remote"),
    ("joystick", "joystick"),
    ("modem", "router"),
    ("hard disc", "hard drive"),
    ("monitor", "monitor"),
    ("screen", "monitor"),
    ("loudspeaker", "speaker"),
    ("radio", "radio"),
    ("digital watch", "watch"),
    ("analog clock", "clock"),
    ("digital clock", "clock"),
    ("wall clock", "clock"),
    ("stopwatch", "stopwatch"),
    ("sunglasses", "sunglasses"),
    ("sunglass", "sunglasses"),
    ("wallet", "wallet"),
    ("purse", "purse"),
    ("lipstick", "lipstick"),
    ("perfume", "perfume bottle"),
    ("lotion", "lotion"),
    ("sunscreen", "sunscreen"),
    ("face powder", "compact"),
    ("hair slide", "hair clip"),
    ("lighter", "lighter"),
    ("matchstick", "matches"),
    ("candle", "candle"),
    ("table lamp", "lamp"),
    ("lampshade", "lamp"),
    ("padlock", "padlock"),
    ("combination lock", "padlock"),
    ("safety pin", "pin"),
    ("screwdriver", "screwdriver"),
    ("hammer", "hammer"),
    ("power drill", "drill"),
    ("magnetic compass", "compass"),
    ("loupe", "magnifier"),
    ("binoculars", "binoculars"),
    ("lens cap", "lens cap"),
    ("reflex camera", "camera"),
    ("Polaroid camera", "camera"),
    ("cassette", "cassette"),
    ("Band Aid", "plaster"),
    ("syringe", "syringe"),
    ("thimble", "thimble"),
    ("whistle", "whistle"),
    ("harmonica", "harmonica"),
    ("ocarina", "ocarina"),
    ("maraca", "maraca"),
    ("ping-pong ball", "ball"),
    ("golf ball", "ball"),
    ("tennis ball", "ball"),
    ("baseball", "ball"),
    ("croquet ball", "ball"),
    ("teddy", "teddy bear"),
    ("piggy bank", "piggy bank"),
    ("jigsaw puzzle", "puzzle"),
    ("dishrag", "cloth"),
    ("handkerchief", "handkerchief"),
    ("paper towel", "paper towel"),
    ("toilet tissue", "tissue"),
    ("soap dispenser", "soap dispenser"),
    ("shopping basket", "basket"),
    ("hamper", "basket"),
    ("bucket", "bucket"),
    ("mitten", "glove"),
    ("sock", "sock"),
    ("necklace", "necklace"),
    ("buckle", "buckle"),
    ("chain", "chain"),
    ("knot", "rope"),
    ("bottlecap", "bottle cap"),
    ("hook", "hook"),
    ("nail", "nail"),
    ("screw", "screw"),
    ("spindle", "spool"),
    ("wool", "yarn"),
    ("French loaf", "bread"),
    ("bagel", "bagel"),
    ("pretzel", "pretzel"),
    ("cheeseburger", "burger"),
    ("hotdog", "hot dog"),
    ("pizza", "pizza"),
    ("potpie", "pie"),
    ("burrito", "burrito"),
    ("meat loaf", "meat loaf"),
    ("dough", "dough"),
    ("head cabbage", "cabbage"),
    ("broccoli", "broccoli"),
    ("cauliflower", "cauliflower"),
    ("zucchini", "zucchini"),
    ("spaghetti squash", "squash"),
    ("acorn squash", "squash"),
    ("butternut squash", "squash"),
    ("cucumber", "cucumber"),
    ("artichoke", "artichoke"),
    ("bell pepper", "pepper"),
    ("mushroom", "mushroom"),
    ("Granny Smith", "apple"),
    ("strawberry", "strawberry"),
    ("orange", "orange"),
    ("lemon", "lemon"),
    ("fig", "fig"),
    ("pineapple", "pineapple"),
    ("banana", "banana"),
    ("custard apple", "custard apple"),
    ("pomegranate", "pomegranate"),
    ("corn", "corn"),
    ("acorn", "acorn"),
    ("chocolate sauce", "bowl"),
    ("ice lolly", "ice lolly"),
    ("abacus", "abacus"),
    ("apron", "apron"),
    ("balloon", "balloon"),
    ("barometer", "barometer"),
    ("basketball", "ball"),
    ("soccer ball", "ball"),
    ("rugby ball", "ball"),
    ("volleyball", "ball"),
    ("bath towel", "towel"),
    ("bib", "bib"),
    ("bolo tie", "tie"),
    ("Windsor tie", "tie"),
    ("bow tie", "bow tie"),
    ("carpenter's kit", "toolbox"),
    ("cassette player", "cassette player"),
    ("CD player", "cd player"),
    ("tape player", "tape player"),
    ("Christmas stocking", "stocking"),
    ("clog", "shoe"),
    ("Loafer", "shoe"),
    ("running shoe", "shoe"),
    ("sandal", "sandal"),
    ("cowboy boot", "boot"),
    ("cowboy hat", "hat"),
    ("sombrero", "hat"),
    ("bonnet", "hat"),
    ("mortarboard", "hat"),
    ("bathing cap", "cap"),
    ("shower cap", "shower cap"),
    ("crash helmet", "helmet"),
    ("football helmet", "helmet"),
    ("crate", "crate"),
    ("desktop computer", "computer"),
    ("printer", "printer"),
    ("projector", "projector"),
    ("television", "television"),
    ("microphone", "microphone"),
    ("switch", "switch"),
    ("diaper", "nappy"),
    ("nipple", "baby bottle"),
    ("drum", "drum"),
    ("drumstick", "drumstick"),
    ("dumbbell", "dumbbell"),
    ("electric fan", "fan"),
    ("espresso maker", "coffee machine"),
    ("toaster", "toaster"),
    ("waffle iron", "waffle iron"),
    ("iron", "iron"),
    ("hair spray", "hair spray"),
    ("hand blower", "hair dryer"),
    ("hatchet", "hatchet"),
    ("plane", "plane"),
    ("hourglass", "hourglass"),
    ("jack-o'-lantern", "pumpkin"),
    ("jean", "jeans"),
    ("jersey", "shirt"),
    ("sweatshirt", "sweatshirt"),
    ("cardigan", "sweater"),
    ("pajama", "pyjamas"),
    ("stole", "scarf"),
    ("feather boa", "scarf"),
    ("velvet", "cloth"),
    ("quilt", "blanket"),
    ("pillow", "cushion"),
    ("doormat", "mat"),
    ("prayer rug", "rug"),
    ("knee pad", "knee pad"),
    ("mailbag", "bag"),
    ("plastic bag", "plastic bag"),
    ("mask", "mask"),
    ("ski mask", "hat"),
    ("mortar", "mortar"),
    ("mousetrap", "mouse trap"),
    ("pick", "plectrum"),
    ("pinwheel", "pinwheel"),
    ("puck", "puck"),
    ("racket", "racket"),
    ("reel", "reel"),
    ("scale", "scales"),
    ("slide rule", "slide rule"),
    ("snorkel", "snorkel"),
    ("spotlight", "torch"),
    ("torch", "torch"),
    ("stethoscope", "stethoscope"),
    ("tripod", "tripod"),
    ("umbrella", "umbrella"),
    ("wig", "wig"),
    ("accordion", "accordion"),
    ("flute", "flute"),
    ("oboe", "oboe"),
    ("cornet", "trumpet"),
    ("violin", "violin"),
    ("panpipe", "pan pipes"),
    ("jackfruit", "jackfruit"),
    ("cardoon", "cardoon"),
    ("buckeye", "chestnut"),
    ("hip", "rose hip"),
    ("daisy", "flower"),
    ("yellow lady's slipper", "flower"),
    ("agaric", "mushroom"),
    ("bolete", "mushroom"),
    ("hen-of-the-woods", "mushroom"),
    ("ear", "corn"),
    ("honeycomb", "honeycomb"),
];

/// COCO classes that are tabletop things, and their noun (ImageNet has no fork).
pub const COCO_NOUNS: &[(&str, &str)] = &[
    ("bottle", "bottle"),
    ("wine glass", "glass"),
    ("cup", "cup"),
    ("fork", "fork"),
    ("knife", "knife"),
    ("spoon", "spoon"),
    ("bowl", "bowl"),
    ("banana", "banana"),
    ("apple", "apple"),
    ("sandwich", "sandwich"),
    ("orange", "orange"),
    ("broccoli", "broccoli"),
    ("carrot", "carrot"),
    ("hot dog", "hot dog"),
    ("pizza", "pizza"),
    ("donut", "donut"),
    ("cake", "cake"),
    ("laptop", "laptop"),
    ("mouse", "mouse"),
    ("remote", "remote"),
    ("keyboard", "keyboard"),
    ("cell phone", "phone"),
    ("book", "book"),
    ("clock", "clock"),
    ("vase", "vase"),
    ("teddy bear", "teddy bear"),
    ("toothbrush", "toothbrush"),
    ("sports ball", "ball"),
    ("potted plant", "plant"),
    ("handbag", "bag"),
    ("backpack", "bag"),
    ("tie", "tie"),
];

/// What the models said about one object.
pub struct Evidence<'a> {
    /// MobileNetV2's logits and the ImageNet class names in their order.
    pub logits: &'a [f32],
    pub imagenet: &'a [String],
    /// The detector's best class and score for the box the object came from.
    pub coco: Option<(usize, f32)>,
    pub mask: Option<&'a Mask>,
}

/// Thresholds of [`noun`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NounParams {
    /// The least probability (summed over the ImageNet classes of one noun) that names it.
    pub min_confidence: f32,
    /// The least detector score that names a noun ImageNet cannot (a fork).
    pub min_detector: f32,
}

impl Default for NounParams {
    fn default() -> Self {
        NounParams {
            min_confidence: 0.3,
            min_detector: 0.35,
        }
    }
}

/// The object's noun and how sure of it the evidence is, in [0, 1].
///
/// ImageNet's probability mass is summed per noun; the detector's class names a noun
/// ImageNet cannot give (a fork) or breaks a tie it agrees with; a flat round mask is a
/// plate when the classes are unsure between dishes; otherwise "object".
pub fn noun(e: &Evidence, p: &NounParams) -> (String, f32) {
    let probs = softmax(e.logits);
    let mut mass: Vec<(&str, f32)> = Vec::new();
    for (name, prob) in e.imagenet.iter().zip(&probs) {
        if let Some((_, n)) = IMAGENET.iter().find(|(c, _)| c == name) {
            match mass.iter_mut().find(|(m, _)| m == n) {
                Some(slot) => slot.1 += prob,
                None => mass.push((n, *prob)),
            }
        }
    }
    let coco = e.coco.and_then(|(class, score)| {
        let name = COCO.get(class)?;
        let (_, n) = COCO_NOUNS.iter().find(|(c, _)| c == name)?;
        Some((*n, score))
    });
    // The detector's noun adds its agreement to ImageNet's mass for the same noun.
    if let Some((n, score)) = coco {
        match mass.iter_mut().find(|(m, _)| *m == n) {
            Some(slot) => slot.1 = (slot.1 + 0.5 * score).min(1.0),
            None if score >= p.min_detector => mass.push((n, score)),
            None => {}
        }
    }
    mass.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(b.0)));
    if let Some(&(n, c)) = mass.first()
        && c >= p.min_confidence
    {
        return (n.to_owned(), c);
    }
    let dishes: f32 = mass
        .iter()
        .filter(|(n, _)| matches!(*n, "plate" | "bowl" | "dish" | "tray"))
        .map(|(_, c)| c)
        .sum();
    if e.mask.is_some_and(round) && dishes >= p.min_confidence / 2.0 {
        return ("plate".to_owned(), dishes);
    }
    (UNKNOWN.to_owned(), mass.first().map_or(0.0, |m| m.1))
}

/// Whether a mask is nearly a filled disc seen from above.
fn round(m: &Mask) -> bool {
    let (_, major, minor) = m.principal_axes();
    if major <= 0.0 {
        return false;
    }
    // A filled disc of radius r has area pi r^2 and both deviations r / 2.
    let r = 2.0 * major;
    let fill = m.area() as f64 / (std::f64::consts::PI * r * r);
    minor / major > 0.85 && (0.85..1.15).contains(&fill)
}

fn softmax(logits: &[f32]) -> Vec<f32> {
    let max = logits.iter().copied().fold(f32::MIN, f32::max);
    let exp: Vec<f32> = logits.iter().map(|l| (l - max).exp()).collect();
    let sum: f32 = exp.iter().sum();
    exp.into_iter().map(|e| e / sum).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(list: &[&str]) -> Vec<String> {
        list.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn the_mass_of_a_nouns_classes_adds_up() {
        // espresso and cup are both "cup": together they outweigh the mug.
        let imagenet = names(&["espresso", "cup", "coffee mug", "tench"]);
        let e = Evidence {
            logits: &[2.0, 1.5, 2.2, -5.0],
            imagenet: &imagenet,
            coco: None,
            mask: None,
        };
        let (n, c) = noun(&e, &NounParams::default());
        assert_eq!(n, "cup");
        assert!(c > 0.5 && c <= 1.0, "{c}");
    }

    #[test]
    fn the_detector_names_what_imagenet_cannot_and_nothing_confident_is_an_object() {
        let imagenet = names(&["tench", "goldfish", "great white shark", "plate"]);
        let flat = [0.0; 4];
        let fork = COCO.iter().position(|c| *c == "fork").unwrap();
        let e = Evidence {
            logits: &flat,
            imagenet: &imagenet,
            coco: Some((fork, 0.6)),
            mask: None,
        };
        assert_eq!(noun(&e, &NounParams::default()).0, "fork");
        let weak = Evidence {
            coco: Some((fork, 0.2)),
            ..e
        };
        assert_eq!(noun(&weak, &NounParams::default()).0, UNKNOWN);
        // A flat round mask with some dish evidence is a plate.
        let disc = Mask::from_fn(100, 100, |u, v| {
            (u as f64 - 49.5).hypot(v as f64 - 49.5) < 40.0
        })
        .unwrap();
        let e = Evidence {
            logits: &[0.0, 0.0, 0.0, 0.2],
            imagenet: &imagenet,
            coco: None,
            mask: Some(&disc),
        };
        assert_eq!(noun(&e, &NounParams::default()).0, "plate");
        let bar = Mask::from_fn(100, 100, |u, v| {
            (10..90).contains(&u) && (45..55).contains(&v)
        })
        .unwrap();
        assert!(!round(&bar) && round(&disc));
    }

    #[test]
    fn every_mapped_class_exists_and_the_vocabulary_is_plain() {
        let imagenet: Vec<String> = include_str!("../../models/embedder/imagenet_classes.txt")
            .lines()
            .map(str::to_owned)
            .collect();
        for (c, _) in IMAGENET {
            assert!(imagenet.iter().any(|n| n == c), "no ImageNet class `{c}`");
        }
        for (c, _) in COCO_NOUNS {
            assert!(COCO.contains(c), "no COCO class `{c}`");
        }
        let mut all: Vec<&str> = IMAGENET.iter().chain(COCO_NOUNS).map(|(_, n)| *n).collect();
        all.sort_unstable();
        all.dedup();
        assert!(all.len() > 220, "{}", all.len());
        assert!(
            all.iter()
                .all(|n| n.chars().all(|c| c.is_ascii_lowercase() || c == ' '))
        );
    }
}

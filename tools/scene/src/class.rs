//! The object vocabulary: the classes of the paper's scenes and a few more.

use serde::{Deserialize, Serialize};

/// An object class, named by the noun a caption would use.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Class {
    Fork,
    Knife,
    Spoon,
    Plate,
    Bowl,
    Mug,
    Keyboard,
    Mouse,
    Tablet,
    Apple,
    Orange,
    Banana,
    Basket,
}

impl Class {
    pub const ALL: [Class; 13] = [
        Class::Fork,
        Class::Knife,
        Class::Spoon,
        Class::Plate,
        Class::Bowl,
        Class::Mug,
        Class::Keyboard,
        Class::Mouse,
        Class::Tablet,
        Class::Apple,
        Class::Orange,
        Class::Banana,
        Class::Basket,
    ];

    /// The noun of a caption ("a red apple on a table" → "apple").
    pub fn noun(self) -> &'static str {
        match self {
            Class::Fork => "fork",
            Class::Knife => "knife",
            Class::Spoon => "spoon",
            Class::Plate => "plate",
            Class::Bowl => "bowl",
            Class::Mug => "mug",
            Class::Keyboard => "keyboard",
            Class::Mouse => "mouse",
            Class::Tablet => "tablet",
            Class::Apple => "apple",
            Class::Orange => "orange",
            Class::Banana => "banana",
            Class::Basket => "basket",
        }
    }

    pub fn plural(self) -> &'static str {
        match self {
            Class::Knife => "knives",
            Class::Mouse => "mice",
            Class::Fork => "forks",
            Class::Spoon => "spoons",
            Class::Plate => "plates",
            Class::Bowl => "bowls",
            Class::Mug => "mugs",
            Class::Keyboard => "keyboards",
            Class::Tablet => "tablets",
            Class::Apple => "apples",
            Class::Orange => "oranges",
            Class::Banana => "bananas",
            Class::Basket => "baskets",
        }
    }

    pub fn from_noun(noun: &str) -> Option<Class> {
        let n = noun.trim().to_ascii_lowercase();
        Class::ALL
            .into_iter()
            .find(|c| c.noun() == n || c.plural() == n)
    }

    /// Whether the binary mask is nearly unchanged by a half turn, so that ICP alone
    /// cannot tell the two ends apart (Section III-E: knives, forks, spoons, keyboards).
    pub fn half_turn_ambiguous(self) -> bool {
        matches!(
            self,
            Class::Fork | Class::Knife | Class::Spoon | Class::Keyboard | Class::Tablet
        )
    }

    /// Whether a half turn leaves the object looking the same (a basket's woven rectangle):
    /// its orientation is defined only up to a half turn.
    pub fn half_turn_symmetric(self) -> bool {
        matches!(self, Class::Basket)
    }

    /// Whether any rotation leaves the object looking the same (so orientation is moot).
    pub fn round(self) -> bool {
        matches!(
            self,
            Class::Plate | Class::Bowl | Class::Apple | Class::Orange
        )
    }

    /// Whether the class is moved by default (a basket stays where it is).
    pub fn movable(self) -> bool {
        !matches!(self, Class::Basket)
    }
}

impl std::fmt::Display for Class {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.noun())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nouns_and_plurals_round_trip() {
        for c in Class::ALL {
            assert_eq!(Class::from_noun(c.noun()), Some(c));
            assert_eq!(Class::from_noun(c.plural()), Some(c));
        }
        assert_eq!(Class::from_noun("Knives"), Some(Class::Knife));
        assert_eq!(Class::from_noun("teapot"), None);
    }
}

//! Where each BDDL category's MJCF lives in LIBERO's asset tree, and which
//! scene each problem class builds on: the tables of libero 0.1.1's
//! `envs/objects/*.py` (`@register_object` classes) and `envs/problems/*.py`.

use std::path::PathBuf;

use crate::bddl::Category;

/// The four object families; each keeps its XMLs under its own folder.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    /// `HopeBaseObject`: `stable_hope_objects/{dir}/{dir}.xml`.
    Hope,
    /// `GoogleScannedObject`: `stable_scanned_objects/{dir}/{dir}.xml`.
    Scanned,
    /// `TurbosquidObjects`: `turbosquid_objects/{dir}/{dir}.xml`.
    Turbosquid,
    /// `ArticulatedObject`: `articulated_objects/{dir}.xml`.
    Articulated,
}

/// Every registered category of libero 0.1.1, its family and its folder
/// (only `rack` differs from its category: its class passes `simple_rack`).
/// Categories are the class names in snake case, as `register_object` keys them.
const CATEGORIES: &[(&str, Family, &str)] = &[
    ("akita_black_bowl", Family::Scanned, "akita_black_bowl"),
    ("alphabet_soup", Family::Hope, "alphabet_soup"),
    ("basin_faucet", Family::Articulated, "basin_faucet"),
    ("basket", Family::Scanned, "basket"),
    ("bbq_sauce", Family::Hope, "bbq_sauce"),
    ("black_book", Family::Turbosquid, "black_book"),
    ("bowl_drainer", Family::Turbosquid, "bowl_drainer"),
    ("butter", Family::Hope, "butter"),
    ("chefmate_8_frypan", Family::Scanned, "chefmate_8_frypan"),
    ("cherries", Family::Hope, "cherries"),
    ("chocolate_pudding", Family::Hope, "chocolate_pudding"),
    ("cookies", Family::Hope, "cookies"),
    ("corn", Family::Hope, "corn"),
    ("cream_cheese", Family::Hope, "cream_cheese"),
    ("desk_caddy", Family::Turbosquid, "desk_caddy"),
    ("dining_set_group", Family::Turbosquid, "dining_set_group"),
    ("faucet", Family::Articulated, "faucet"),
    ("flat_stove", Family::Articulated, "flat_stove"),
    (
        "glazed_rim_porcelain_ramekin",
        Family::Scanned,
        "glazed_rim_porcelain_ramekin",
    ),
    ("ketchup", Family::Hope, "ketchup"),
    ("macaroni_and_cheese", Family::Hope, "macaroni_and_cheese"),
    ("mayo", Family::Hope, "mayo"),
    ("microwave", Family::Articulated, "microwave"),
    ("milk", Family::Hope, "milk"),
    ("moka_pot", Family::Turbosquid, "moka_pot"),
    ("new_salad_dressing", Family::Hope, "new_salad_dressing"),
    ("orange_juice", Family::Hope, "orange_juice"),
    ("plate", Family::Scanned, "plate"),
    ("popcorn", Family::Hope, "popcorn"),
    ("porcelain_mug", Family::Turbosquid, "porcelain_mug"),
    ("rack", Family::Scanned, "simple_rack"),
    ("red_coffee_mug", Family::Turbosquid, "red_coffee_mug"),
    ("salad_dressing", Family::Hope, "salad_dressing"),
    ("short_cabinet", Family::Articulated, "short_cabinet"),
    ("short_fridge", Family::Articulated, "short_fridge"),
    ("slide_cabinet", Family::Articulated, "slide_cabinet"),
    ("tomato_sauce", Family::Hope, "tomato_sauce"),
    ("white_bowl", Family::Scanned, "white_bowl"),
    ("white_cabinet", Family::Articulated, "white_cabinet"),
    ("white_storage_box", Family::Turbosquid, "white_storage_box"),
    ("white_yellow_mug", Family::Turbosquid, "white_yellow_mug"),
    ("window", Family::Articulated, "window"),
    ("wine_bottle", Family::Turbosquid, "wine_bottle"),
    ("wine_rack", Family::Turbosquid, "wine_rack"),
    ("wooden_cabinet", Family::Articulated, "wooden_cabinet"),
    ("wooden_shelf", Family::Turbosquid, "wooden_shelf"),
    ("wooden_tray", Family::Turbosquid, "wooden_tray"),
    (
        "wooden_two_layer_shelf",
        Family::Turbosquid,
        "wooden_two_layer_shelf",
    ),
    ("yellow_book", Family::Turbosquid, "yellow_book"),
];

/// Fixture categories that are part of the arena, not an asset of their own
/// (`_load_fixtures_in_arena` skips them; the scene XML holds them).
const ARENA_FIXTURES: &[&str] = &[
    "floor",
    "table",
    "kitchen_table",
    "living_room_table",
    "study_table",
    "coffee_table",
];

/// Problem class (BDDL `problem`, lower-cased) and its default scene XML.
const SCENES: &[(&str, &str)] = &[
    (
        "libero_floor_manipulation",
        "scenes/libero_floor_base_style.xml",
    ),
    (
        "libero_tabletop_manipulation",
        "scenes/libero_tabletop_base_style.xml",
    ),
    (
        "libero_kitchen_tabletop_manipulation",
        "scenes/libero_kitchen_tabletop_base_style.xml",
    ),
    (
        "libero_living_room_tabletop_manipulation",
        "scenes/libero_living_room_tabletop_base_style.xml",
    ),
    (
        "libero_study_tabletop_manipulation",
        "scenes/libero_study_base_style.xml",
    ),
    (
        "libero_coffee_table_manipulation",
        "scenes/libero_coffee_table_base_style.xml",
    ),
];

/// A category LIBERO does not know, or one with no file of its own.
#[derive(Debug, thiserror::Error)]
pub enum AssetError {
    #[error("category {category} is part of the arena and has no XML of its own")]
    ArenaFixture { category: String },
    #[error("unknown category {category} (libero 0.1.1 registers {known} categories)")]
    UnknownCategory { category: String, known: usize },
    #[error("unknown problem class {problem}; known: {known}")]
    UnknownProblem { problem: String, known: String },
}

/// The object's MJCF, relative to the asset tree (`.deps/libero-0.1.1/assets`).
pub fn object_xml(category: &Category) -> Result<PathBuf, AssetError> {
    let name = category.0.as_str();
    if ARENA_FIXTURES.contains(&name) {
        return Err(AssetError::ArenaFixture {
            category: name.to_string(),
        });
    }
    let (_, family, dir) =
        CATEGORIES
            .iter()
            .find(|(c, _, _)| *c == name)
            .ok_or(AssetError::UnknownCategory {
                category: name.to_string(),
                known: CATEGORIES.len(),
            })?;
    Ok(PathBuf::from(match family {
        Family::Hope => format!("stable_hope_objects/{dir}/{dir}.xml"),
        Family::Scanned => format!("stable_scanned_objects/{dir}/{dir}.xml"),
        Family::Turbosquid => format!("turbosquid_objects/{dir}/{dir}.xml"),
        Family::Articulated => format!("articulated_objects/{dir}.xml"),
    }))
}

/// The family of a category, for its placement defaults (docs/libero.md).
pub fn family(category: &Category) -> Option<Family> {
    CATEGORIES
        .iter()
        .find(|(c, _, _)| *c == category.0)
        .map(|(_, f, _)| *f)
}

/// Whether a fixture category is the arena itself (the floor, a table).
pub fn is_arena_fixture(category: &Category) -> bool {
    ARENA_FIXTURES.contains(&category.0.as_str())
}

/// The scene XML a problem class loads by default, relative to the asset tree.
pub fn scene_xml(problem: &str) -> Result<PathBuf, AssetError> {
    SCENES
        .iter()
        .find(|(p, _)| *p == problem)
        .map(|(_, s)| PathBuf::from(s))
        .ok_or_else(|| AssetError::UnknownProblem {
            problem: problem.to_string(),
            known: SCENES
                .iter()
                .map(|(p, _)| *p)
                .collect::<Vec<_>>()
                .join(", "),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn maps_each_family_and_refuses_arena_and_unknown_categories() {
        let xml = |c: &str| object_xml(&Category(c.to_string())).map(|p| p.display().to_string());
        assert_eq!(
            xml("alphabet_soup").ok().as_deref(),
            Some("stable_hope_objects/alphabet_soup/alphabet_soup.xml")
        );
        assert_eq!(
            xml("basket").ok().as_deref(),
            Some("stable_scanned_objects/basket/basket.xml")
        );
        assert_eq!(
            xml("rack").ok().as_deref(),
            Some("stable_scanned_objects/simple_rack/simple_rack.xml")
        );
        assert_eq!(
            xml("moka_pot").ok().as_deref(),
            Some("turbosquid_objects/moka_pot/moka_pot.xml")
        );
        assert_eq!(
            xml("microwave").ok().as_deref(),
            Some("articulated_objects/microwave.xml")
        );
        assert!(matches!(
            object_xml(&Category("floor".into())),
            Err(AssetError::ArenaFixture { .. })
        ));
        assert!(matches!(
            object_xml(&Category("teapot".into())),
            Err(AssetError::UnknownCategory { .. })
        ));
        assert!(scene_xml("libero_floor_manipulation").is_ok());
        assert!(scene_xml("libero_moon_manipulation").is_err());
    }
}

//! The arena of a problem class: its scene XML as LIBERO's arena classes
//! and `_load_model` leave it (`envs/arenas/`, `envs/bddl_base_domain.py`),
//! and what the class fixes about the robot and the cameras.

use crate::LiberoRoot;
use crate::assets;
use crate::bddl::Problem;

use super::mjcf::{self, Element};
use super::{Parts, SceneError, take, vec3, vec4};

/// `ENVIRONMENT_COLLISION_COLOR` (`utils/mjcf_utils.py`), for the arena's
/// collision geoms other than the floor (`Arena.__init__`).
const ARENA_COLLISION_RGBA: &str = "0.5 0.5 0 1";

/// A camera LIBERO's problem class moves or adds (`_setup_camera`, through
/// robosuite's `Arena.set_camera`): world pose, quaternion w x y z.
pub(crate) struct CameraPose {
    name: &'static str,
    pos: [f64; 3],
    quat: [f64; 4],
}

/// What a problem class fixes about its arena.
pub(crate) struct ArenaSpec {
    /// The fixture its regions name, whose body holds their sites
    /// (`workspace_name`).
    pub workspace: &'static str,
    /// File names that replace those of the `texplane` and `tex-wall`
    /// textures (`envs/arenas/style.py`, `get_texture_filename`).
    pub floor_texture: &'static str,
    pub wall_texture: &'static str,
    /// The robot's root body (`base_xpos_offset`).
    pub robot_base: [f64; 3],
    pub cameras: &'static [CameraPose],
}

/// `Libero_Floor_Manipulation` (`envs/problems/libero_floor_manipulation.py`):
/// `scene_properties` light-gray floor and light-gray-plaster walls, the
/// `OnTheGroundPanda` at `base_xpos_offset["empty"]`, and its cameras.
const FLOOR: ArenaSpec = ArenaSpec {
    workspace: "floor",
    floor_texture: "light-gray-floor-tile.png",
    wall_texture: "light-gray-plaster.png",
    robot_base: [-0.6, 0.0, 0.0],
    cameras: &[
        CameraPose {
            name: "agentview",
            pos: [0.8965773716836134, 5.216182733499864e-07, 0.65],
            quat: [
                0.6182166934013367,
                0.3432307541370392,
                0.3432314395904541,
                0.6182177066802979,
            ],
        },
        CameraPose {
            name: "frontview",
            pos: [1.0, 0.0, 0.65],
            quat: [0.56, 0.43, 0.43, 0.56],
        },
        CameraPose {
            name: "galleryview",
            pos: [2.844547668904445, 2.1279684793440667, 3.128616846013882],
            quat: [
                0.42261379957199097,
                0.23374411463737488,
                0.41646939516067505,
                0.7702690958976746,
            ],
        },
    ],
};

/// `TargetZone` (`envs/objects/target_zones.py`): a region's site is a box
/// this high (half height, m) whose centre is this far above the workspace.
const ZONE_HALF_HEIGHT: f64 = 0.007;
const ZONE_Z: f64 = 0.02;
/// bddl_utils' region colour when the file gives none: invisible blue.
const ZONE_RGBA: [f64; 4] = [0.0, 0.0, 1.0, 0.0];

/// The arena of a problem class; Tabletop, Kitchen, Living Room and Study
/// (`TableArena` and its kin, which generate the table) come next.
pub(crate) fn spec(problem: &str) -> Result<&'static ArenaSpec, SceneError> {
    match problem {
        "libero_floor_manipulation" => Ok(&FLOOR),
        _ => Err(SceneError::UnsupportedArena {
            problem: problem.to_string(),
        }),
    }
}

/// The problem class's scene XML as `EmptyArena` and `_load_model` leave it:
/// absolute asset paths, the floor and wall textures of `scene_properties`,
/// collision geoms recoloured, LIBERO's camera poses, and a box site on the
/// workspace body for each region on it (`_load_sites_in_arena`).
/// `set_origin([0, 0, 0])` moves nothing and is left out.
pub(crate) fn arena(
    root: &LiberoRoot,
    problem: &Problem,
    spec: &ArenaSpec,
) -> Result<Parts, SceneError> {
    let path = root.assets().join(assets::scene_xml(&problem.name)?);
    let missing = |what: &str| SceneError::Arena {
        path: path.display().to_string(),
        what: what.to_string(),
    };
    let mut scene = Element::read(&path)?;
    let folder = path.parent().unwrap_or(std::path::Path::new("."));
    let mut assets = take(&mut scene, "asset");
    mjcf::resolve_asset_files(&mut assets, folder);
    for (texture, file) in [
        ("texplane", spec.floor_texture),
        ("tex-wall", spec.wall_texture),
    ] {
        let t = assets
            .iter_mut()
            .find(|a| a.tag == "texture" && a.attr("name") == Some(texture))
            .ok_or_else(|| missing(&format!("texture {texture}")))?;
        let old = t.attr("file").unwrap_or_default();
        let dir = std::path::Path::new(old).parent().unwrap_or(folder);
        t.set("file", dir.join(file).display().to_string());
    }
    let mut world = Element::new("worldbody", &[]);
    world.children = take(&mut scene, "worldbody");
    world.recolor_collision_geoms(ARENA_COLLISION_RGBA, |g| g.attr("name") == Some("floor"));
    for c in spec.cameras {
        match world.find_mut("camera", c.name) {
            Some(cam) => {
                cam.set("pos", vec3(c.pos));
                cam.set("quat", vec4(c.quat));
            }
            None => world.children.push(Element::new(
                "camera",
                &[
                    ("name", c.name),
                    ("pos", &vec3(c.pos)),
                    ("quat", &vec4(c.quat)),
                ],
            )),
        }
    }
    let floor = world
        .find_mut("body", spec.workspace)
        .ok_or_else(|| missing(&format!("body {}", spec.workspace)))?;
    for region in &problem.regions {
        if region.target.0 != spec.workspace {
            continue;
        }
        // LIBERO uses the first rectangle (`ranges[0]`).
        let Some(r) = region.ranges.first() else {
            continue;
        };
        let size = [
            (r.x_max - r.x_min) / 2.0,
            (r.y_max - r.y_min) / 2.0,
            ZONE_HALF_HEIGHT,
        ];
        let pos = [(r.x_max + r.x_min) / 2.0, (r.y_max + r.y_min) / 2.0, ZONE_Z];
        floor.children.push(Element::new(
            "site",
            &[
                ("name", &region.key()),
                ("pos", &vec3(pos)),
                ("quat", "1 0 0 0"),
                ("rgba", &vec4(region.rgba.unwrap_or(ZONE_RGBA))),
                ("size", &vec3(size)),
                ("type", "box"),
            ],
        ));
    }
    Ok(Parts {
        assets,
        bodies: world.children,
        actuators: take(&mut scene, "actuator"),
        sensors: take(&mut scene, "sensor"),
    })
}

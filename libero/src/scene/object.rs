//! One LIBERO object from its own XML, as robosuite's `MujocoXMLObject`
//! extracts it (`models/objects/objects.py`, `_get_object_subtree`): the
//! body named `object` becomes `{name}_main`, with a free joint and a site.

use std::path::Path;

use super::mjcf::{Element, resolve_asset_files};
use super::{Parts, SceneError};

/// Every LIBERO object class passes `joints=[dict(type="free",
/// damping="0.0005")]` (`envs/objects/*.py`).
const FREE_JOINT_DAMPING: &str = "0.0005";

/// The object `name` of the XML at `path`, with a free joint when `free`
/// (objects) and none otherwise (fixtures, `joints=None`).
pub(crate) fn object(path: &Path, name: &str, free: bool) -> Result<Parts, SceneError> {
    let mut file = Element::read(path)?;
    if file.child("default").is_some() {
        return Err(SceneError::Unsupported {
            path: path.display().to_string(),
            what: "<default> classes".to_string(),
        });
    }
    // `worldbody.find("./body/body[@name='object']")`: the outer body and its
    // placement sites (bottom_site, top_site, horizontal_radius_site) stay
    // behind; they only feed the placement sampler.
    let mut body = file
        .section("worldbody")
        .iter()
        .filter(|b| b.tag == "body")
        .flat_map(|b| b.children.iter())
        .find(|b| b.tag == "body" && b.attr("name") == Some("object"))
        .cloned()
        .ok_or(SceneError::NoObjectBody {
            path: path.display().to_string(),
        })?;
    body.set("name", "main");
    // Unnamed geoms are `g{i}`, i counting every geom of the subtree.
    let mut i = 0;
    body.walk_mut(&mut |e| {
        if e.tag == "geom" {
            if e.attr("name").is_none() {
                e.set("name", format!("g{i}"));
            }
            i += 1;
        }
    });
    if free {
        body.children.push(Element::new(
            "joint",
            &[
                ("name", "joint0"),
                ("type", "free"),
                ("damping", FREE_JOINT_DAMPING),
            ],
        ));
    }
    // `get_site_attrib_template` with `rgba` "1 0 0 0", named default_site.
    body.children.push(Element::new(
        "site",
        &[
            ("pos", "0 0 0"),
            ("size", "0.002 0.002 0.002"),
            ("rgba", "1 0 0 0"),
            ("type", "sphere"),
            ("group", "0"),
            ("name", "default_site"),
        ],
    ));
    let prefix = format!("{name}_");
    body.add_prefix(&prefix);
    body.hide_sites();

    let mut assets = file
        .children
        .iter_mut()
        .find(|c| c.tag == "asset")
        .map(|a| std::mem::take(&mut a.children))
        .unwrap_or_default();
    resolve_asset_files(&mut assets, path.parent().unwrap_or(Path::new(".")));
    for a in &mut assets {
        a.add_prefix(&prefix);
    }
    // `ManipulationTask.merge_objects` takes the body and the assets only.
    Ok(Parts {
        assets,
        bodies: vec![body],
        ..Parts::default()
    })
}

//! A small owned MJCF element tree: read from an asset file, edited the way
//! robosuite's `MujocoXML` edits its ElementTree (absolute asset paths, name
//! prefixes, default geom names, collision colours), and written back as text.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use super::SceneError;

/// One XML element; text and comments are dropped (MJCF carries none that
/// matter).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Element {
    pub tag: String,
    /// In file order, so the output diffs cleanly against the input.
    pub attrs: Vec<(String, String)>,
    pub children: Vec<Element>,
}

/// Attributes that hold or reference names: robosuite's
/// `MUJOCO_NAMED_ATTRIBUTES` (`utils/mjcf_utils.py`), the set its
/// `add_prefix` rewrites.
const NAMED_ATTRIBUTES: &[&str] = &[
    "class",
    "childclass",
    "name",
    "objname",
    "material",
    "texture",
    "joint",
    "joint1",
    "joint2",
    "jointinparent",
    "geom",
    "geom1",
    "geom2",
    "mesh",
    "fixed",
    "actuator",
    "tendon",
    "tendon1",
    "tendon2",
    "slidesite",
    "cranksite",
    "body",
    "body1",
    "body2",
    "hfield",
    "target",
    "prefix",
    "site",
];

impl Element {
    pub fn new(tag: &str, attrs: &[(&str, &str)]) -> Self {
        Self {
            tag: tag.to_string(),
            attrs: attrs
                .iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect(),
            children: Vec::new(),
        }
    }

    /// Reads an MJCF file; its root is `<mujoco>`.
    pub fn read(path: &Path) -> Result<Self, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            path: path.display().to_string(),
            source,
        })?;
        let doc = roxmltree::Document::parse(&text).map_err(|source| SceneError::Xml {
            path: path.display().to_string(),
            source,
        })?;
        Ok(Self::from_node(doc.root_element()))
    }

    fn from_node(node: roxmltree::Node<'_, '_>) -> Self {
        Self {
            tag: node.tag_name().name().to_string(),
            attrs: node
                .attributes()
                .map(|a| (a.name().to_string(), a.value().to_string()))
                .collect(),
            children: node
                .children()
                .filter(|c| c.is_element())
                .map(Self::from_node)
                .collect(),
        }
    }

    pub fn attr(&self, key: &str) -> Option<&str> {
        self.attrs
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    }

    /// Sets an attribute, keeping its place if it exists.
    pub fn set(&mut self, key: &str, value: impl Into<String>) {
        let value = value.into();
        match self.attrs.iter_mut().find(|(k, _)| k == key) {
            Some((_, v)) => *v = value,
            None => self.attrs.push((key.to_string(), value)),
        }
    }

    pub fn remove(&mut self, key: &str) {
        self.attrs.retain(|(k, _)| k != key);
    }

    pub fn child(&self, tag: &str) -> Option<&Element> {
        self.children.iter().find(|c| c.tag == tag)
    }

    /// The children of the first `<tag>` child, or none.
    pub fn section(&self, tag: &str) -> &[Element] {
        self.child(tag).map_or(&[], |c| c.children.as_slice())
    }

    /// Depth-first, this element first (ElementTree's `iter` order, which
    /// robosuite's `sort_elements` and `add_prefix` walk).
    pub fn walk_mut(&mut self, f: &mut impl FnMut(&mut Element)) {
        f(self);
        for c in &mut self.children {
            c.walk_mut(f);
        }
    }

    /// The first element named `name` with this tag, searching depth first.
    pub fn find_mut(&mut self, tag: &str, name: &str) -> Option<&mut Element> {
        if self.tag == tag && self.attr("name") == Some(name) {
            return Some(self);
        }
        self.children.iter_mut().find_map(|c| c.find_mut(tag, name))
    }

    /// robosuite's `add_prefix`: every named attribute that does not already
    /// start with the prefix gets it.
    pub fn add_prefix(&mut self, prefix: &str) {
        self.walk_mut(&mut |e| {
            for (k, v) in &mut e.attrs {
                if NAMED_ATTRIBUTES.contains(&k.as_str()) && !v.starts_with(prefix) {
                    v.insert_str(0, prefix);
                }
            }
        });
    }

    /// robosuite's `recolor_collision_geoms`: geoms of group 0 (or none) get
    /// `rgba` and lose their material. Only what a collision-mesh render
    /// shows; robosuite's cameras hide group 0.
    pub fn recolor_collision_geoms(&mut self, rgba: &str, keep: impl Fn(&Element) -> bool) {
        self.walk_mut(&mut |e| {
            if e.tag == "geom" && matches!(e.attr("group"), None | Some("0")) && !keep(e) {
                e.set("rgba", rgba);
                e.remove("material");
            }
        });
    }

    /// robosuite's state after every reset: `visualize` with every setting
    /// off (`environments/base.py`, `_reset_internal`) hides each site of the
    /// robot, the gripper and the objects (`set_sites_visibility` flips the
    /// sign of a positive alpha; alpha 0 hides them alike). MuJoCo's default
    /// site colour is 0.5 0.5 0.5 1.
    pub fn hide_sites(&mut self) {
        self.walk_mut(&mut |e| {
            if e.tag == "site" {
                let rgb = e
                    .attr("rgba")
                    .map(|c| c.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
                    .unwrap_or_else(|| "0.5 0.5 0.5".to_string());
                e.set("rgba", format!("{rgb} 0"));
            }
        });
    }

    pub fn write(&self, out: &mut String, depth: usize) {
        let pad = "  ".repeat(depth);
        // `write!` into a String cannot fail.
        let _ = write!(out, "{pad}<{}", self.tag);
        for (k, v) in &self.attrs {
            let _ = write!(out, " {k}=\"{}\"", escape(v));
        }
        if self.children.is_empty() {
            out.push_str("/>\n");
        } else {
            out.push_str(">\n");
            for c in &self.children {
                c.write(out, depth + 1);
            }
            let _ = writeln!(out, "{pad}</{}>", self.tag);
        }
    }
}

/// robosuite's `resolve_asset_dependency`: every `file` of an `<asset>`
/// child joined to the folder of the XML that names it (robosuite ignores
/// the file's own `<compiler meshdir>`, and so does this).
pub(crate) fn resolve_asset_files(assets: &mut [Element], folder: &Path) {
    for a in assets {
        if let Some(file) = a.attr("file") {
            let path: PathBuf = folder.join(file);
            a.set("file", path.display().to_string());
        }
    }
}

fn escape(v: &str) -> String {
    v.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn prefixes_references_once_and_writes_escaped_text() {
        let mut e = Element::new("body", &[("name", "a"), ("pos", "0 0 1")]);
        e.children.push(Element::new(
            "geom",
            &[("mesh", "m"), ("material", "p_mat")],
        ));
        e.add_prefix("p_");
        assert_eq!(e.attr("name"), Some("p_a"));
        assert_eq!(e.attr("pos"), Some("0 0 1"));
        // robosuite's rule: a value already starting with the prefix is kept.
        assert_eq!(e.children[0].attr("material"), Some("p_mat"));
        assert_eq!(e.children[0].attr("mesh"), Some("p_m"));
        e.set("name", "a&\"b\"");
        let mut out = String::new();
        e.write(&mut out, 0);
        assert_eq!(
            out,
            "<body name=\"a&amp;&quot;b&quot;\" pos=\"0 0 1\">\n  <geom mesh=\"p_m\" material=\"p_mat\"/>\n</body>\n"
        );
    }

    #[test]
    fn recolours_only_collision_geoms() {
        let mut e = Element::new("body", &[]);
        e.children
            .push(Element::new("geom", &[("group", "1"), ("material", "v")]));
        e.children.push(Element::new("geom", &[("material", "c")]));
        e.recolor_collision_geoms("0 0.5 0 1", |_| false);
        assert_eq!(e.children[0].attr("material"), Some("v"));
        assert_eq!(e.children[1].attr("material"), None);
        assert_eq!(e.children[1].attr("rgba"), Some("0 0.5 0 1"));
    }
}

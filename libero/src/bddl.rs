//! LIBERO's BDDL problem files: s-expressions naming the arena, the regions
//! objects are placed in, the fixtures and objects, and the initial and goal
//! predicates.
//!
//! Names, categories and predicates are lower-cased, as LIBERO's tokenizer
//! (bddl 1.0.1's `scan_tokens`) lower-cases the whole file before reading it;
//! the language instruction keeps its case. Comments run from `;` to the end of
//! the line.

use std::fmt;
use std::path::Path;

/// One BDDL problem, as `libero/libero/envs/bddl_utils.py`'s
/// `robosuite_parse_problem` reads it.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// The problem class, e.g. `libero_floor_manipulation`: it picks the arena.
    pub name: String,
    pub domain: String,
    /// The instruction, words joined by one space.
    pub language: String,
    pub regions: Vec<Region>,
    /// Arena pieces and fixed furniture, in file order.
    pub fixtures: Vec<Declared>,
    /// Movable objects in file order, which is the order of their free joints
    /// in LIBERO's model (and so in its initial states).
    pub objects: Vec<Declared>,
    pub obj_of_interest: Vec<ObjectName>,
    pub init: Vec<Predicate>,
    pub goal: Formula,
}

/// The name of an object, fixture or region instance, e.g. `basket_1`.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ObjectName(pub String);

/// An object or fixture class, e.g. `alphabet_soup`: it names the asset.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Category(pub String);

impl fmt::Display for ObjectName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl fmt::Display for Category {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// An instance and its class, from `name - category` in `:objects` or `:fixtures`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Declared {
    pub name: ObjectName,
    pub category: Category,
}

/// A named region on a target (a fixture or an object).
#[derive(Debug, Clone, PartialEq)]
pub struct Region {
    pub name: String,
    pub target: ObjectName,
    /// Rectangles to sample placements from, relative to the workspace; empty
    /// for regions an object's XML defines as a site (e.g. `contain_region`).
    pub ranges: Vec<Rect>,
    /// (min, max) yaw in radians, where the file gives one.
    pub yaw_rotation: Option<(f64, f64)>,
    pub rgba: Option<[f64; 4]>,
}

impl Region {
    /// The name predicates use for this region: LIBERO keys regions by
    /// `{target}_{name}`, e.g. `floor_bin_region` or `basket_1_contain_region`.
    pub fn key(&self) -> String {
        format!("{}_{}", self.target, self.name)
    }
}

/// An axis-aligned rectangle, written `(x_min y_min x_max y_max)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    pub x_min: f64,
    pub y_min: f64,
    pub x_max: f64,
    pub y_max: f64,
}

/// The predicates LIBERO evaluates (`envs/predicates/__init__.py`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum PredicateKind {
    On,
    In,
    Up,
    Open,
    Close,
    TurnOn,
    TurnOff,
    True,
    False,
}

impl PredicateKind {
    fn parse(word: &str) -> Option<Self> {
        Some(match word {
            "on" => Self::On,
            "in" => Self::In,
            "up" => Self::Up,
            "open" => Self::Open,
            "close" => Self::Close,
            "turnon" => Self::TurnOn,
            "turnoff" => Self::TurnOff,
            "true" => Self::True,
            "false" => Self::False,
            _ => return None,
        })
    }
}

/// An atomic predicate, e.g. `(On alphabet_soup_1 floor_target_object_region)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Predicate {
    pub kind: PredicateKind,
    pub args: Vec<ObjectName>,
    /// Where it is written, for errors further on.
    pub line: usize,
}

/// A goal: predicates under And, Or and Not.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Formula {
    Atom(Predicate),
    And(Vec<Formula>),
    Or(Vec<Formula>),
    Not(Box<Formula>),
}

impl Formula {
    /// The atomic predicates, depth first.
    pub fn atoms(&self) -> Vec<&Predicate> {
        let mut out = Vec::new();
        self.collect_atoms(&mut out);
        out
    }

    fn collect_atoms<'a>(&'a self, out: &mut Vec<&'a Predicate>) {
        match self {
            Self::Atom(p) => out.push(p),
            Self::And(fs) | Self::Or(fs) => fs.iter().for_each(|f| f.collect_atoms(out)),
            Self::Not(f) => f.collect_atoms(out),
        }
    }
}

/// What is wrong with a BDDL file; `line` is 1-based.
#[derive(Debug, thiserror::Error)]
pub enum BddlError {
    #[error("reading {path}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("line {line}: '(' is never closed")]
    Unclosed { line: usize },
    #[error("line {line}: ')' closes nothing")]
    UnexpectedClose { line: usize },
    #[error("line {line}: text after the problem's closing ')'")]
    TrailingInput { line: usize },
    #[error("line {line}: expected {expected}, found {found}")]
    Expected {
        line: usize,
        expected: &'static str,
        found: String,
    },
    #[error("line {line}: unknown section {section}")]
    UnknownSection { line: usize, section: String },
    #[error("line {line}: section {section} appears twice")]
    DuplicateSection { line: usize, section: String },
    #[error("the problem has no {section} section")]
    MissingSection { section: &'static str },
    #[error("line {line}: unknown region attribute {attribute}")]
    UnknownRegionAttribute { line: usize, attribute: String },
    #[error("line {line}: {text} is not a number")]
    BadNumber { line: usize, text: String },
    #[error("line {line}: a range has {count} numbers, a rectangle needs 4")]
    BadRange { line: usize, count: usize },
    #[error("line {line}: {name} is declared without a category (`{name} - CATEGORY`)")]
    Untyped { line: usize, name: String },
    #[error(
        "line {line}: category {category} is declared twice (LIBERO would keep only the second list)"
    )]
    DuplicateCategory { line: usize, category: String },
    #[error("line {line}: unknown predicate {name}")]
    UnknownPredicate { line: usize, name: String },
    #[error("line {line}: Not takes one formula, found {count}")]
    NotArity { line: usize, count: usize },
}

/// Reads and parses one BDDL file.
pub fn parse_file(path: &Path) -> Result<Problem, BddlError> {
    let text = std::fs::read_to_string(path).map_err(|source| BddlError::Io {
        path: path.display().to_string(),
        source,
    })?;
    parse(&text)
}

/// Parses the text of one BDDL problem.
pub fn parse(text: &str) -> Result<Problem, BddlError> {
    let tree = read_tree(text)?;
    let items = tree.list("(define ...)")?;
    let [head, sections @ ..] = items else {
        return Err(tree.expected("(define (problem NAME) ...)"));
    };
    if head.atom("define")? != "define" {
        return Err(head.expected("define"));
    }
    let mut b = Builder::default();
    for section in sections {
        b.section(section)?;
    }
    b.finish()
}

// ---------------------------------------------------------------- reading

#[derive(Debug, Clone, PartialEq)]
enum Sexpr {
    Atom { text: String, line: usize },
    List { items: Vec<Sexpr>, line: usize },
}

impl Sexpr {
    fn line(&self) -> usize {
        match self {
            Self::Atom { line, .. } | Self::List { line, .. } => *line,
        }
    }

    fn describe(&self) -> String {
        match self {
            Self::Atom { text, .. } => format!("'{text}'"),
            Self::List { items, .. } => match items.first() {
                Some(Self::Atom { text, .. }) => format!("a list ({text} ...)"),
                _ => "a list".to_string(),
            },
        }
    }

    fn expected(&self, expected: &'static str) -> BddlError {
        BddlError::Expected {
            line: self.line(),
            expected,
            found: self.describe(),
        }
    }

    fn atom(&self, expected: &'static str) -> Result<&str, BddlError> {
        match self {
            Self::Atom { text, .. } => Ok(text),
            Self::List { .. } => Err(self.expected(expected)),
        }
    }

    fn list(&self, expected: &'static str) -> Result<&[Sexpr], BddlError> {
        match self {
            Self::List { items, .. } => Ok(items),
            Self::Atom { .. } => Err(self.expected(expected)),
        }
    }

    fn number(&self) -> Result<f64, BddlError> {
        let text = self.atom("a number")?;
        text.parse().map_err(
            |_parse_error: std::num::ParseFloatError| BddlError::BadNumber {
                line: self.line(),
                text: text.to_string(),
            },
        )
    }
}

/// Splits into `(`, `)` and words (runs of anything else but whitespace), as
/// bddl's `scan_tokens` does, and builds the one top-level list.
fn read_tree(text: &str) -> Result<Sexpr, BddlError> {
    let mut stack: Vec<(Vec<Sexpr>, usize)> = Vec::new();
    let mut done: Option<Sexpr> = None;
    for (index, raw_line) in text.lines().enumerate() {
        let line = index + 1;
        let code = raw_line.split(';').next().unwrap_or("");
        let mut rest = code;
        while let Some(c) = rest.chars().next() {
            if c.is_whitespace() {
                rest = &rest[c.len_utf8()..];
                continue;
            }
            if done.is_some() {
                return Err(BddlError::TrailingInput { line });
            }
            match c {
                '(' => {
                    stack.push((Vec::new(), line));
                    rest = &rest[1..];
                }
                ')' => {
                    let (items, open_line) =
                        stack.pop().ok_or(BddlError::UnexpectedClose { line })?;
                    let list = Sexpr::List {
                        items,
                        line: open_line,
                    };
                    match stack.last_mut() {
                        Some((parent, _)) => parent.push(list),
                        None => done = Some(list),
                    }
                    rest = &rest[1..];
                }
                _ => {
                    let end = rest
                        .find(|c: char| c.is_whitespace() || c == '(' || c == ')')
                        .unwrap_or(rest.len());
                    let atom = Sexpr::Atom {
                        text: rest[..end].to_string(),
                        line,
                    };
                    match stack.last_mut() {
                        Some((parent, _)) => parent.push(atom),
                        None => {
                            return Err(BddlError::Expected {
                                line,
                                expected: "'(define'",
                                found: format!("'{}'", &rest[..end]),
                            });
                        }
                    }
                    rest = &rest[end..];
                }
            }
        }
    }
    if let Some((_, line)) = stack.last() {
        return Err(BddlError::Unclosed { line: *line });
    }
    done.ok_or(BddlError::Expected {
        line: 1,
        expected: "'(define'",
        found: "nothing".to_string(),
    })
}

fn lower(s: &str) -> String {
    s.to_lowercase()
}

// ---------------------------------------------------------------- sections

#[derive(Default)]
struct Builder {
    name: Option<String>,
    domain: Option<String>,
    language: Option<String>,
    regions: Option<Vec<Region>>,
    fixtures: Option<Vec<Declared>>,
    objects: Option<Vec<Declared>>,
    obj_of_interest: Option<Vec<ObjectName>>,
    init: Option<Vec<Predicate>>,
    goal: Option<Formula>,
}

fn set<T>(slot: &mut Option<T>, value: T, section: &str, line: usize) -> Result<(), BddlError> {
    if slot.is_some() {
        return Err(BddlError::DuplicateSection {
            line,
            section: section.to_string(),
        });
    }
    *slot = Some(value);
    Ok(())
}

impl Builder {
    fn section(&mut self, section: &Sexpr) -> Result<(), BddlError> {
        let items = section.list("a section (:NAME ...)")?;
        let Some(head) = items.first() else {
            return Err(section.expected("a section (:NAME ...)"));
        };
        let key = lower(head.atom("a section name")?);
        let body = &items[1..];
        let line = section.line();
        match key.as_str() {
            "problem" => {
                let [name] = body else {
                    return Err(section.expected("(problem NAME)"));
                };
                set(
                    &mut self.name,
                    lower(name.atom("a problem name")?),
                    &key,
                    line,
                )
            }
            ":domain" => {
                let [name] = body else {
                    return Err(section.expected("(:domain NAME)"));
                };
                set(
                    &mut self.domain,
                    lower(name.atom("a domain name")?),
                    &key,
                    line,
                )
            }
            ":language" => {
                let words = body
                    .iter()
                    .map(|w| w.atom("a word"))
                    .collect::<Result<Vec<_>, _>>()?;
                set(&mut self.language, words.join(" "), &key, line)
            }
            ":regions" => {
                let regions = body.iter().map(region).collect::<Result<Vec<_>, _>>()?;
                set(&mut self.regions, regions, &key, line)
            }
            ":fixtures" => set(&mut self.fixtures, declarations(body)?, &key, line),
            ":objects" => set(&mut self.objects, declarations(body)?, &key, line),
            ":obj_of_interest" => {
                let names = body
                    .iter()
                    .map(|w| Ok(ObjectName(lower(w.atom("an object name")?))))
                    .collect::<Result<Vec<_>, BddlError>>()?;
                set(&mut self.obj_of_interest, names, &key, line)
            }
            ":init" => {
                let preds = body.iter().map(predicate).collect::<Result<Vec<_>, _>>()?;
                set(&mut self.init, preds, &key, line)
            }
            ":goal" => {
                let [formula_expr] = body else {
                    return Err(section.expected("(:goal FORMULA)"));
                };
                set(&mut self.goal, formula(formula_expr)?, &key, line)
            }
            _ => Err(BddlError::UnknownSection {
                line: head.line(),
                section: key,
            }),
        }
    }

    fn finish(self) -> Result<Problem, BddlError> {
        Ok(Problem {
            name: self.name.ok_or(BddlError::MissingSection {
                section: "(problem NAME)",
            })?,
            domain: self
                .domain
                .ok_or(BddlError::MissingSection { section: ":domain" })?,
            language: self.language.ok_or(BddlError::MissingSection {
                section: ":language",
            })?,
            regions: self.regions.unwrap_or_default(),
            fixtures: self.fixtures.unwrap_or_default(),
            objects: self.objects.ok_or(BddlError::MissingSection {
                section: ":objects",
            })?,
            obj_of_interest: self.obj_of_interest.unwrap_or_default(),
            init: self
                .init
                .ok_or(BddlError::MissingSection { section: ":init" })?,
            goal: self
                .goal
                .ok_or(BddlError::MissingSection { section: ":goal" })?,
        })
    }
}

/// `a b - cat c - cat2`: every name before a `- category` gets that category.
fn declarations(body: &[Sexpr]) -> Result<Vec<Declared>, BddlError> {
    let mut out = Vec::new();
    let mut pending: Vec<&Sexpr> = Vec::new();
    let mut categories: Vec<String> = Vec::new();
    let mut words = body.iter();
    while let Some(word) = words.next() {
        let text = word.atom("a name or '-'")?;
        if text != "-" {
            pending.push(word);
            continue;
        }
        let Some(cat_expr) = words.next() else {
            return Err(word.expected("a category after '-'"));
        };
        let category = lower(cat_expr.atom("a category")?);
        if pending.is_empty() {
            return Err(word.expected("a name before '-'"));
        }
        if categories.contains(&category) {
            return Err(BddlError::DuplicateCategory {
                line: cat_expr.line(),
                category,
            });
        }
        categories.push(category.clone());
        for name in pending.drain(..) {
            out.push(Declared {
                name: ObjectName(lower(name.atom("a name")?)),
                category: Category(category.clone()),
            });
        }
    }
    if let Some(name) = pending.first() {
        return Err(BddlError::Untyped {
            line: name.line(),
            name: lower(name.atom("a name")?),
        });
    }
    Ok(out)
}

/// `(name (:target t) (:ranges ((x0 y0 x1 y1) ...)) (:yaw_rotation ((a b))) (:rgba (r g b a)))`.
fn region(expr: &Sexpr) -> Result<Region, BddlError> {
    let items = expr.list("a region (NAME (:target ...) ...)")?;
    let [name, attributes @ ..] = items else {
        return Err(expr.expected("a region (NAME (:target ...) ...)"));
    };
    let name = lower(name.atom("a region name")?);
    let mut target = None;
    let mut ranges = Vec::new();
    let mut yaw_rotation = None;
    let mut rgba = None;
    for attribute in attributes {
        let parts = attribute.list("a region attribute (:KEY ...)")?;
        let [key, value] = parts else {
            return Err(attribute.expected("a region attribute (:KEY VALUE)"));
        };
        match lower(key.atom("a region attribute name")?).as_str() {
            ":target" => target = Some(ObjectName(lower(value.atom("a target name")?))),
            ":ranges" => {
                for rect in value.list("a list of rectangles")? {
                    let nums = rect.list("a rectangle (x_min y_min x_max y_max)")?;
                    let [x_min, y_min, x_max, y_max] = nums else {
                        return Err(BddlError::BadRange {
                            line: rect.line(),
                            count: nums.len(),
                        });
                    };
                    ranges.push(Rect {
                        x_min: x_min.number()?,
                        y_min: y_min.number()?,
                        x_max: x_max.number()?,
                        y_max: y_max.number()?,
                    });
                }
            }
            ":yaw_rotation" => {
                // LIBERO keeps the last pair when several are given.
                for pair in value.list("a list of (min max) pairs")? {
                    let [lo, hi] = pair.list("a (min max) pair")? else {
                        return Err(pair.expected("a (min max) pair"));
                    };
                    yaw_rotation = Some((lo.number()?, hi.number()?));
                }
            }
            ":rgba" => {
                let [r, g, b, a] = value.list("(r g b a)")? else {
                    return Err(value.expected("(r g b a)"));
                };
                rgba = Some([r.number()?, g.number()?, b.number()?, a.number()?]);
            }
            other => {
                return Err(BddlError::UnknownRegionAttribute {
                    line: key.line(),
                    attribute: other.to_string(),
                });
            }
        }
    }
    let target = target.ok_or_else(|| expr.expected("a region with (:target NAME)"))?;
    Ok(Region {
        name,
        target,
        ranges,
        yaw_rotation,
        rgba,
    })
}

fn predicate(expr: &Sexpr) -> Result<Predicate, BddlError> {
    let items = expr.list("a predicate (NAME ARG ...)")?;
    let Some(head) = items.first() else {
        return Err(expr.expected("a predicate (NAME ARG ...)"));
    };
    let word = lower(head.atom("a predicate name")?);
    let kind = PredicateKind::parse(&word).ok_or(BddlError::UnknownPredicate {
        line: head.line(),
        name: word,
    })?;
    let args = items[1..]
        .iter()
        .map(|a| Ok(ObjectName(lower(a.atom("a predicate argument")?))))
        .collect::<Result<Vec<_>, BddlError>>()?;
    Ok(Predicate {
        kind,
        args,
        line: expr.line(),
    })
}

fn formula(expr: &Sexpr) -> Result<Formula, BddlError> {
    let items = expr.list("a formula")?;
    let Some(head) = items.first() else {
        return Err(expr.expected("a formula"));
    };
    let children = || {
        items[1..]
            .iter()
            .map(formula)
            .collect::<Result<Vec<_>, _>>()
    };
    match lower(head.atom("a predicate or And/Or/Not")?).as_str() {
        "and" => Ok(Formula::And(children()?)),
        "or" => Ok(Formula::Or(children()?)),
        "not" => {
            let mut inner = children()?;
            if inner.len() != 1 {
                return Err(BddlError::NotArity {
                    line: expr.line(),
                    count: inner.len(),
                });
            }
            Ok(Formula::Not(Box::new(inner.remove(0))))
        }
        _ => Ok(Formula::Atom(predicate(expr)?)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = "\
(define (problem LIBERO_Floor_Manipulation)
  (:domain robosuite)
  (:language Pick the Soup ; a comment
     and place it)
  (:regions
    (bin_region (:target floor) (:ranges ((-0.01 0.25 0.01 0.27))))
    (cabinet_region (:target floor) (:ranges ((0 0 1 1) (2 2 3 3)))
       (:yaw_rotation ((0.5 1.5))))
    (contain_region (:target basket_1)))
  (:fixtures floor - floor)
  (:objects soup_1 soup_2 - alphabet_soup basket_1 - basket)
  (:obj_of_interest soup_1 basket_1)
  (:init (On soup_1 floor_bin_region) (Open basket_1))
  (:goal (And (In soup_1 basket_1_contain_region) (Or (Up soup_2) (Not (On soup_2 basket_1)))))
)
";

    #[test]
    fn parses_every_section_of_a_small_problem() -> anyhow::Result<()> {
        let p = parse(SMALL)?;
        assert_eq!(p.name, "libero_floor_manipulation");
        assert_eq!(p.domain, "robosuite");
        assert_eq!(p.language, "Pick the Soup and place it");
        assert_eq!(p.regions.len(), 3);
        assert_eq!(p.regions[0].key(), "floor_bin_region");
        assert_eq!(
            p.regions[0].ranges,
            vec![Rect {
                x_min: -0.01,
                y_min: 0.25,
                x_max: 0.01,
                y_max: 0.27
            }]
        );
        assert_eq!(p.regions[0].yaw_rotation, None);
        assert_eq!(p.regions[1].ranges.len(), 2);
        assert_eq!(p.regions[1].yaw_rotation, Some((0.5, 1.5)));
        assert!(p.regions[2].ranges.is_empty());
        assert_eq!(p.regions[2].key(), "basket_1_contain_region");
        let objects: Vec<(&str, &str)> = p
            .objects
            .iter()
            .map(|d| (d.name.0.as_str(), d.category.0.as_str()))
            .collect();
        assert_eq!(
            objects,
            [
                ("soup_1", "alphabet_soup"),
                ("soup_2", "alphabet_soup"),
                ("basket_1", "basket")
            ]
        );
        assert_eq!(
            p.fixtures,
            vec![Declared {
                name: ObjectName("floor".into()),
                category: Category("floor".into())
            }]
        );
        assert_eq!(
            p.obj_of_interest,
            vec![ObjectName("soup_1".into()), ObjectName("basket_1".into())]
        );
        assert_eq!(p.init.len(), 2);
        assert_eq!(p.init[0].kind, PredicateKind::On);
        assert_eq!(p.init[0].line, 13);
        assert_eq!(p.init[1].kind, PredicateKind::Open);
        let Formula::And(goal) = &p.goal else {
            anyhow::bail!("goal is not an And: {:?}", p.goal)
        };
        assert_eq!(goal.len(), 2);
        assert!(matches!(&goal[1], Formula::Or(fs) if matches!(&fs[1], Formula::Not(_))));
        let kinds: Vec<PredicateKind> = p.goal.atoms().iter().map(|a| a.kind).collect();
        assert_eq!(
            kinds,
            [PredicateKind::In, PredicateKind::Up, PredicateKind::On]
        );
        Ok(())
    }

    fn error_of(text: &str) -> String {
        match parse(text) {
            Ok(p) => panic!("parsed malformed input: {p:?}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn malformed_input_is_refused_with_its_line() {
        let unclosed = SMALL.replace("(:fixtures floor - floor)", "(:fixtures floor - floor");
        assert_eq!(error_of(&unclosed), "line 1: '(' is never closed");
        assert_eq!(error_of("\n)"), "line 2: ')' closes nothing");
        let bad_range = SMALL.replace("(-0.01 0.25 0.01 0.27)", "(-0.01 0.25 0.01)");
        assert_eq!(
            error_of(&bad_range),
            "line 6: a range has 3 numbers, a rectangle needs 4"
        );
        let bad_number = SMALL.replace("0.25 0.01", "0.25x 0.01");
        assert_eq!(error_of(&bad_number), "line 6: 0.25x is not a number");
        let unknown = SMALL.replace("(Open basket_1)", "(Squash basket_1)");
        assert_eq!(error_of(&unknown), "line 13: unknown predicate squash");
        let untyped = SMALL.replace("basket_1 - basket)", "basket_1)");
        assert_eq!(
            error_of(&untyped),
            "line 11: basket_1 is declared without a category (`basket_1 - CATEGORY`)"
        );
        let no_goal = SMALL.replace("(:goal", "(:gaol");
        assert_eq!(error_of(&no_goal), "line 14: unknown section :gaol");
        let not2 = SMALL.replace("(Not (On soup_2 basket_1))", "(Not (Up a) (Up b))");
        assert_eq!(error_of(&not2), "line 14: Not takes one formula, found 2");
        let dup = SMALL.replace("basket_1 - basket)", "basket_1 - alphabet_soup)");
        assert!(error_of(&dup).starts_with("line 11: category alphabet_soup is declared twice"));
        let missing = SMALL.replace("(:init (On soup_1 floor_bin_region) (Open basket_1))", "");
        assert_eq!(error_of(&missing), "the problem has no :init section");
        assert_eq!(
            error_of("(define (problem x)) (more)"),
            "line 1: text after the problem's closing ')'"
        );
        assert_eq!(
            error_of("(problem x)"),
            "line 1: expected define, found 'problem'"
        );
        assert_eq!(error_of(""), "line 1: expected '(define', found nothing");
    }
}

//! The look-up table from a voted class to five finger commands (paper, Table VI).

use std::ops::Range;
use std::path::Path;

use serde::Deserialize;

/// Finger order of a [`FingerCommand`].
pub const FINGERS: [&str; 5] = ["thumb", "index", "middle", "ring", "little"];

/// Five finger commands in [0, 1]: 0 fully relaxed, 1 fully contracted (paper, Appendix).
/// Built only through [`FingerCommand::new`], so every value is finite and in range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FingerCommand([f32; 5]);

impl FingerCommand {
    /// All fingers relaxed.
    pub const RELAXED: FingerCommand = FingerCommand([0.0; 5]);

    /// Checks every value is in [0, 1]; returns the index of the first that is not.
    pub fn new(values: [f32; 5]) -> Result<FingerCommand, usize> {
        match values.iter().position(|v| !(0.0..=1.0).contains(v)) {
            Some(i) => Err(i),
            None => Ok(FingerCommand(values)),
        }
    }

    /// Thumb, index, middle, ring, little.
    pub fn values(&self) -> [f32; 5] {
        self.0
    }
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Gesture {
    /// Gesture name.
    pub name: String,
    /// Finger commands.
    pub fingers: FingerCommand,
}

/// Class id -> finger commands. Class `i` is row `i`.
#[derive(Debug, Clone, PartialEq)]
pub struct FingerTable {
    rows: Vec<Gesture>,
}

/// A table file that cannot be used. Names the file, the line and the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TableError {
    /// Unreadable, or not TOML of the table's shape.
    #[error(transparent)]
    File(#[from] crate::text_file::FileError),
    /// A field with a bad value.
    #[error("{file}:{line}: field `{field}`: {reason}")]
    Field {
        /// Path.
        file: String,
        /// 1-based line.
        line: usize,
        /// Field, e.g. `class[3].fingers`.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// An empty table.
    #[error("{file}: the table has no [[class]] entries")]
    Empty {
        /// Path.
        file: String,
    },
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct FileRepr {
    class: Vec<toml::Spanned<RowRepr>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RowRepr {
    id: toml::Spanned<i64>,
    name: toml::Spanned<String>,
    fingers: toml::Spanned<Vec<toml::Spanned<f64>>>,
}

/// The paper's Table VI rows, verbatim (names and values as printed).
const TABLE_VI: [(&str, [f32; 5]); 15] = [
    ("Thumb", [1.0, 0.0, 0.0, 0.0, 0.0]),
    ("Index", [0.0, 1.0, 0.0, 0.0, 0.0]),
    ("Middle", [0.0, 0.0, 1.0, 0.0, 0.0]),
    ("Ring", [0.0, 0.0, 0.0, 1.0, 0.0]),
    ("Little", [0.0, 0.0, 0.0, 0.0, 1.0]),
    ("Thumb-Index", [1.0, 1.0, 0.0, 0.0, 0.0]),
    ("Thumb-Middle", [1.0, 0.0, 1.0, 0.0, 0.0]),
    ("Thumb-Ring", [1.0, 0.0, 0.0, 1.0, 0.0]),
    ("Thumb-Little", [1.0, 0.0, 0.0, 0.0, 1.0]),
    ("Hand Close", [0.0, 0.0, 0.0, 0.0, 0.0]),
    ("Index-Middle", [0.0, 1.0, 1.0, 0.0, 0.0]),
    ("Middle-Ring", [0.0, 0.0, 1.0, 1.0, 0.0]),
    ("Ring-Little", [0.0, 0.0, 0.0, 1.0, 1.0]),
    ("Index-Middle-Ring", [0.0, 1.0, 1.0, 1.0, 0.0]),
    ("Middle-Ring-Little", [0.0, 0.0, 1.0, 1.0, 1.0]),
];

/// Class id of "Hand Close" in Table VI.
pub const HAND_CLOSE: usize = 9;

impl Default for FingerTable {
    /// Table VI with one deviation: "Hand Close" is all ones (every finger fully contracted).
    /// The paper prints it as all zeros, which contradicts its own rule (1 = fully contracted)
    /// and would make "Hand Close" open the hand. [`FingerTable::paper_verbatim`] keeps the
    /// printed row.
    fn default() -> Self {
        let mut t = Self::paper_verbatim();
        t.rows[HAND_CLOSE].fingers = FingerCommand([1.0; 5]);
        t
    }
}

impl FingerTable {
    /// Table VI exactly as printed, "Hand Close" = all zeros included.
    pub fn paper_verbatim() -> Self {
        FingerTable { rows: TABLE_VI.iter().map(|(n, v)| Gesture { name: n.to_string(), fingers: FingerCommand(*v) }).collect() }
    }

    /// Reads a table file (see `tables/default.toml` for the format).
    pub fn load(path: impl AsRef<Path>) -> Result<Self, TableError> {
        let path = path.as_ref();
        let text = crate::text_file::read(path)?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses table TOML; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, TableError> {
        let line_of = |span: Range<usize>| crate::text_file::line_of(text, span.start);
        let repr: FileRepr = toml::from_str(text).map_err(|e| crate::text_file::parse_error(file, text, &e, None))?;
        if repr.class.is_empty() {
            return Err(TableError::Empty { file: file.to_string() });
        }
        let n = repr.class.len();
        let mut rows: Vec<Option<Gesture>> = vec![None; n];
        for (i, row) in repr.class.iter().enumerate() {
            let row = row.get_ref();
            let field = |f: &str| format!("class[{i}].{f}");
            let bad = |span: Range<usize>, f: &str, reason: String| TableError::Field { file: file.to_string(), line: line_of(span), field: field(f), reason };
            let id = *row.id.get_ref();
            if id < 0 || id as usize >= n {
                return Err(bad(row.id.span(), "id", format!("{id} is out of range: {n} classes means ids 0..{n}")));
            }
            let id = id as usize;
            if rows[id].is_some() {
                return Err(bad(row.id.span(), "id", format!("class {id} appears twice")));
            }
            let name = row.name.get_ref().trim();
            if name.is_empty() {
                return Err(bad(row.name.span(), "name", "empty name".into()));
            }
            if let Some(other) = rows.iter().flatten().find(|g| g.name == name) {
                return Err(bad(row.name.span(), "name", format!("{:?} is already used by another class", other.name)));
            }
            let vals = row.fingers.get_ref();
            if vals.len() != 5 {
                return Err(bad(row.fingers.span(), "fingers", format!("expected 5 values (thumb, index, middle, ring, little), found {}", vals.len())));
            }
            let mut v = [0.0f32; 5];
            for (j, x) in vals.iter().enumerate() {
                let val = *x.get_ref();
                if !(0.0..=1.0).contains(&val) {
                    return Err(bad(x.span(), &format!("fingers[{j}]"), format!("{} command {val} is outside [0, 1]", FINGERS[j])));
                }
                v[j] = val as f32;
            }
            rows[id] = Some(Gesture { name: name.to_string(), fingers: FingerCommand(v) });
        }
        // n rows with distinct ids in 0..n cover every class exactly once.
        let rows: Vec<Gesture> = rows.into_iter().flatten().collect();
        debug_assert_eq!(rows.len(), n);
        Ok(FingerTable { rows })
    }

    /// Writes the table in the file format.
    pub fn to_toml(&self) -> String {
        let mut s = String::from("# Class id -> finger commands in [0, 1] (0 relaxed, 1 fully contracted).\n# fingers = [thumb, index, middle, ring, little]\n");
        for (i, g) in self.rows.iter().enumerate() {
            let v = g.fingers.values();
            s.push_str(&format!("\n[[class]]\nid = {i}\nname = {:?}\nfingers = [{:?}, {:?}, {:?}, {:?}, {:?}]\n", g.name, v[0], v[1], v[2], v[3], v[4]));
        }
        s
    }

    /// Number of classes.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether the table is empty (never, for a loaded table).
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Row of `class`, if in range.
    pub fn get(&self, class: usize) -> Option<&Gesture> {
        self.rows.get(class)
    }

    /// Finger commands of `class`, if in range.
    pub fn command(&self, class: usize) -> Option<FingerCommand> {
        self.rows.get(class).map(|g| g.fingers)
    }

    /// All rows in class order.
    pub fn rows(&self) -> &[Gesture] {
        &self.rows
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tables");

    #[test]
    fn default_is_table_vi_with_hand_close_contracted() {
        let t = FingerTable::default();
        assert_eq!(t.len(), 15);
        assert_eq!(t.get(HAND_CLOSE).unwrap().name, "Hand Close");
        assert_eq!(t.command(HAND_CLOSE).unwrap().values(), [1.0; 5]);
        assert_eq!(FingerTable::paper_verbatim().command(HAND_CLOSE).unwrap().values(), [0.0; 5]);
        assert_eq!(t.command(13).unwrap().values(), [0.0, 1.0, 1.0, 1.0, 0.0]); // Index-Middle-Ring
        assert!(t.command(15).is_none());
    }

    #[test]
    fn shipped_files_match_the_built_in_tables() {
        assert_eq!(FingerTable::load(format!("{DIR}/default.toml")).unwrap(), FingerTable::default());
        assert_eq!(FingerTable::load(format!("{DIR}/table6-verbatim.toml")).unwrap(), FingerTable::paper_verbatim());
    }

    #[test]
    fn toml_round_trip() {
        let t = FingerTable::default();
        assert_eq!(FingerTable::parse(&t.to_toml(), "rt.toml").unwrap(), t);
    }

    fn err(text: &str) -> String {
        FingerTable::parse(text, "hand.toml").unwrap_err().to_string()
    }

    #[test]
    fn errors_name_file_line_and_field() {
        let row = |id: &str, name: &str, f: &str| format!("[[class]]\nid = {id}\nname = \"{name}\"\nfingers = {f}\n");
        let ok0 = row("0", "Rest", "[0, 0, 0, 0, 0]");
        assert_eq!(err(&format!("{ok0}{}", row("1", "Fist", "[1, 1, 1.5, 1, 1]"))), "hand.toml:8: field `class[1].fingers[2]`: middle command 1.5 is outside [0, 1]");
        assert_eq!(err(&format!("{ok0}{}", row("0", "Fist", "[1, 1, 1, 1, 1]"))), "hand.toml:6: field `class[1].id`: class 0 appears twice");
        assert_eq!(err(&format!("{ok0}{}", row("1", "Rest", "[1, 1, 1, 1, 1]"))), "hand.toml:7: field `class[1].name`: \"Rest\" is already used by another class");
        assert_eq!(err(&format!("{ok0}{}", row("5", "Fist", "[1, 1, 1, 1, 1]"))), "hand.toml:6: field `class[1].id`: 5 is out of range: 2 classes means ids 0..2");
        assert_eq!(err(&row("0", "Rest", "[0, 0, 0, 0]")), "hand.toml:4: field `class[0].fingers`: expected 5 values (thumb, index, middle, ring, little), found 4");
        assert_eq!(err(&row("0", "Rest", "[0, 0, -0.1, 0, 0]")), "hand.toml:4: field `class[0].fingers[2]`: middle command -0.1 is outside [0, 1]");
        assert_eq!(err(&row("0", "Rest", "[0, 0, nan, 0, 0]")), "hand.toml:4: field `class[0].fingers[2]`: middle command NaN is outside [0, 1]");
        let unknown = err(&format!("{ok0}speed = 3\n"));
        assert!(unknown.starts_with("hand.toml:5: unknown field `speed`"), "{unknown}");
        assert!(err("").contains("missing field `class`"));
    }

    #[test]
    fn finger_command_rejects_out_of_range() {
        assert_eq!(FingerCommand::new([0.0, 0.5, 1.0, 0.0, 2.0]), Err(4));
        assert_eq!(FingerCommand::new([0.0, f32::NAN, 1.0, 0.0, 0.0]), Err(1));
        assert!(FingerCommand::new([0.0, 0.5, 1.0, 0.0, 0.25]).is_ok());
    }
}

//! LIBERO's initial states (`init_files/<suite>/<task>.pruned_init`), read
//! without Python or torch.
//!
//! Each file is a `torch.save` zip archive (stored, not compressed) of
//! `<prefix>/data.pkl` and `<prefix>/version`. The pickle (protocol 2) holds one
//! numpy array, pickled inline by numpy's own `__reduce__`, not as a torch
//! storage: `_reconstruct(ndarray, (0,), b'b')`, then `BUILD` with the state
//! `(1, shape, dtype('f8'), False, bytes)`, the bytes spelled as
//! `_codecs.encode(str, 'latin1')`. This module runs exactly the opcodes those
//! files use (all 130 files of the five suites, per `pickletools.dis`) and
//! refuses anything else.

use std::collections::HashMap;
use std::io::Read;
use std::path::Path;

/// A (rows, cols) array of f64 in row-major order: one row per initial state.
#[derive(Debug, Clone, PartialEq)]
pub struct InitStates {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl InitStates {
    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    /// State `i`: `[time, qpos..., qvel...]` (see the crate docs).
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    pub fn iter(&self) -> impl Iterator<Item = &[f64]> {
        self.data.chunks_exact(self.cols.max(1))
    }
}

/// What is wrong with an initial-state file.
#[derive(Debug, thiserror::Error)]
pub enum InitStatesError {
    #[error("reading {path}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("not a zip archive")]
    Zip(#[from] zip::result::ZipError),
    #[error("reading {entry} from the archive")]
    Entry {
        entry: String,
        source: std::io::Error,
    },
    #[error("the archive has {count} entries named */data.pkl, expected one")]
    NoPickle { count: usize },
    #[error("pickle byte {offset}: the pickle ends inside an opcode")]
    Truncated { offset: usize },
    #[error("pickle byte {offset}: opcode 0x{opcode:02x} is not one these files use")]
    UnsupportedOpcode { offset: usize, opcode: u8 },
    #[error("pickle byte {offset}: protocol {protocol}, expected 2")]
    Protocol { offset: usize, protocol: u8 },
    #[error("pickle byte {offset}: global {module}.{name} is not one these files use")]
    UnsupportedGlobal {
        offset: usize,
        module: String,
        name: String,
    },
    #[error("pickle byte {offset}: {what}")]
    Malformed { offset: usize, what: &'static str },
    #[error("pickle byte {offset}: memo slot {slot} is empty")]
    MissingMemo { offset: usize, slot: u32 },
    #[error("dtype {descr} with byte order {order:?}, expected little-endian f8 ('<f8')")]
    Dtype { descr: String, order: String },
    #[error("array of {dims} dimensions, expected 2")]
    Rank { dims: usize },
    #[error("array is Fortran-ordered, expected C order")]
    FortranOrder,
    #[error("array data has {bytes} bytes, its shape {rows}x{cols} needs {needed}")]
    DataLength {
        bytes: usize,
        rows: usize,
        cols: usize,
        needed: usize,
    },
}

/// Reads one `.pruned_init` file.
pub fn load(path: &Path) -> Result<InitStates, InitStatesError> {
    let bytes = std::fs::read(path).map_err(|source| InitStatesError::Io {
        path: path.display().to_string(),
        source,
    })?;
    from_archive(&bytes)
}

/// Reads the array out of the bytes of a torch-saved archive.
pub fn from_archive(bytes: &[u8]) -> Result<InitStates, InitStatesError> {
    let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes))?;
    let pickles: Vec<String> = archive
        .file_names()
        .filter(|n| n.ends_with("/data.pkl"))
        .map(str::to_string)
        .collect();
    let [entry] = pickles.as_slice() else {
        return Err(InitStatesError::NoPickle {
            count: pickles.len(),
        });
    };
    let mut pickle = Vec::new();
    archive
        .by_name(entry)?
        .read_to_end(&mut pickle)
        .map_err(|source| InitStatesError::Entry {
            entry: entry.clone(),
            source,
        })?;
    from_pickle(&pickle)
}

/// The values the pickle machine handles.
#[derive(Debug, Clone, PartialEq)]
enum Value {
    Mark,
    None,
    Bool(bool),
    Int(i64),
    Str(String),
    Bytes(Vec<u8>),
    Tuple(Vec<Value>),
    Global(Callable),
    /// `numpy.dtype(descr, ...)`, its byte order set by `BUILD`.
    Dtype {
        descr: String,
        order: Option<String>,
    },
    /// `_reconstruct(ndarray, ...)` before `BUILD`, then the array.
    EmptyArray,
    Array(InitStates),
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Callable {
    CodecsEncode,
    Reconstruct,
    Ndarray,
    Dtype,
}

struct Machine<'a> {
    bytes: &'a [u8],
    pos: usize,
    /// Where the opcode being run starts, for errors.
    at: usize,
    stack: Vec<Value>,
    memo: HashMap<u32, Value>,
}

/// Runs a protocol-2 pickle holding one 2-D `<f8` numpy array.
pub fn from_pickle(bytes: &[u8]) -> Result<InitStates, InitStatesError> {
    let mut m = Machine {
        bytes,
        pos: 0,
        at: 0,
        stack: Vec::new(),
        memo: HashMap::new(),
    };
    loop {
        m.at = m.pos;
        let op = m.take(1)?[0];
        match op {
            0x80 => {
                let protocol = m.take(1)?[0];
                if protocol != 2 {
                    return Err(InitStatesError::Protocol {
                        offset: m.at,
                        protocol,
                    });
                }
            }
            b'c' => {
                let module = m.line()?;
                let name = m.line()?;
                let callable = match (module.as_str(), name.as_str()) {
                    ("_codecs", "encode") => Callable::CodecsEncode,
                    ("numpy.core.multiarray", "_reconstruct") => Callable::Reconstruct,
                    ("numpy", "ndarray") => Callable::Ndarray,
                    ("numpy", "dtype") => Callable::Dtype,
                    _ => {
                        return Err(InitStatesError::UnsupportedGlobal {
                            offset: m.at,
                            module,
                            name,
                        });
                    }
                };
                m.stack.push(Value::Global(callable));
            }
            b'q' => {
                let slot = u32::from(m.take(1)?[0]);
                let top = m
                    .stack
                    .last()
                    .ok_or(m.malformed("BINPUT on an empty stack"))?
                    .clone();
                m.memo.insert(slot, top);
            }
            b'h' => {
                let slot = u32::from(m.take(1)?[0]);
                let value = m
                    .memo
                    .get(&slot)
                    .ok_or(InitStatesError::MissingMemo { offset: m.at, slot })?
                    .clone();
                m.stack.push(value);
            }
            b'K' => {
                let v = m.take(1)?[0];
                m.stack.push(Value::Int(i64::from(v)));
            }
            b'J' => {
                let b = m.take(4)?;
                m.stack.push(Value::Int(i64::from(i32::from_le_bytes([
                    b[0], b[1], b[2], b[3],
                ]))));
            }
            b'X' => {
                let b = m.take(4)?;
                let len = u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize;
                let raw = m.take(len)?;
                let text = String::from_utf8(raw.to_vec()).map_err(
                    |_not_utf8: std::string::FromUtf8Error| m.malformed("BINUNICODE is not UTF-8"),
                )?;
                m.stack.push(Value::Str(text));
            }
            b'N' => m.stack.push(Value::None),
            0x88 => m.stack.push(Value::Bool(true)),
            0x89 => m.stack.push(Value::Bool(false)),
            b'(' => m.stack.push(Value::Mark),
            b't' => {
                let mark = m
                    .stack
                    .iter()
                    .rposition(|v| *v == Value::Mark)
                    .ok_or(m.malformed("TUPLE without MARK"))?;
                let items = m.stack.split_off(mark + 1);
                m.stack.pop();
                m.stack.push(Value::Tuple(items));
            }
            0x85..=0x87 => {
                let n = usize::from(op - 0x84);
                if m.stack.len() < n {
                    return Err(m.malformed("TUPLEn on too short a stack"));
                }
                let items = m.stack.split_off(m.stack.len() - n);
                m.stack.push(Value::Tuple(items));
            }
            b'R' => {
                let args = m.pop()?;
                let callable = m.pop()?;
                let result = m.reduce(callable, args)?;
                m.stack.push(result);
            }
            b'b' => {
                let state = m.pop()?;
                let target = m.pop()?;
                let built = m.build(target, state)?;
                m.stack.push(built);
            }
            b'.' => {
                return match (m.stack.pop(), m.stack.is_empty()) {
                    (Some(Value::Array(a)), true) => Ok(a),
                    _ => Err(m.malformed("the pickle does not end with exactly one array")),
                };
            }
            opcode => {
                return Err(InitStatesError::UnsupportedOpcode {
                    offset: m.at,
                    opcode,
                });
            }
        }
    }
}

impl<'a> Machine<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], InitStatesError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.bytes.len());
        let end = end.ok_or(InitStatesError::Truncated { offset: self.at })?;
        let out = &self.bytes[self.pos..end];
        self.pos = end;
        Ok(out)
    }

    fn line(&mut self) -> Result<String, InitStatesError> {
        let rest = &self.bytes[self.pos..];
        let n = rest
            .iter()
            .position(|&b| b == b'\n')
            .ok_or(InitStatesError::Truncated { offset: self.at })?;
        let text = String::from_utf8_lossy(&rest[..n]).into_owned();
        self.pos += n + 1;
        Ok(text)
    }

    fn malformed(&self, what: &'static str) -> InitStatesError {
        InitStatesError::Malformed {
            offset: self.at,
            what,
        }
    }

    fn pop(&mut self) -> Result<Value, InitStatesError> {
        match self.stack.pop() {
            Some(Value::Mark) | None => Err(self.malformed("an operand is missing")),
            Some(v) => Ok(v),
        }
    }

    fn reduce(&self, callable: Value, args: Value) -> Result<Value, InitStatesError> {
        let Value::Tuple(args) = args else {
            return Err(self.malformed("REDUCE arguments are not a tuple"));
        };
        match (callable, args.as_slice()) {
            // Python 2-compatible bytes: each char of the str is one byte.
            (Value::Global(Callable::CodecsEncode), [Value::Str(text), Value::Str(codec)])
                if codec == "latin1" =>
            {
                let bytes = text
                    .chars()
                    .map(|c| u8::try_from(u32::from(c)))
                    .collect::<Result<Vec<u8>, _>>()
                    .map_err(|_not_latin1: std::num::TryFromIntError| {
                        self.malformed("latin1 text has a char above U+00FF")
                    })?;
                Ok(Value::Bytes(bytes))
            }
            (
                Value::Global(Callable::Reconstruct),
                [
                    Value::Global(Callable::Ndarray),
                    Value::Tuple(zero),
                    Value::Bytes(b),
                ],
            ) if zero.as_slice() == [Value::Int(0)] && b.as_slice() == b"b" => {
                Ok(Value::EmptyArray)
            }
            (
                Value::Global(Callable::Dtype),
                [Value::Str(descr), Value::Bool(false), Value::Bool(true)],
            ) => Ok(Value::Dtype {
                descr: descr.clone(),
                order: None,
            }),
            _ => Err(self.malformed("REDUCE of a call these files do not make")),
        }
    }

    fn build(&self, target: Value, state: Value) -> Result<Value, InitStatesError> {
        let Value::Tuple(state) = state else {
            return Err(self.malformed("BUILD state is not a tuple"));
        };
        match (target, state.as_slice()) {
            // numpy's dtype.__setstate__: (version 3, byteorder, subarray, names, fields, elsize, alignment, flags).
            (
                Value::Dtype { descr, .. },
                [
                    Value::Int(3),
                    Value::Str(order),
                    Value::None,
                    Value::None,
                    Value::None,
                    Value::Int(-1),
                    Value::Int(-1),
                    Value::Int(0),
                ],
            ) => Ok(Value::Dtype {
                descr,
                order: Some(order.clone()),
            }),
            // ndarray.__setstate__: (version 1, shape, dtype, is_fortran, raw data).
            (
                Value::EmptyArray,
                [
                    Value::Int(1),
                    Value::Tuple(shape),
                    Value::Dtype { descr, order },
                    Value::Bool(fortran),
                    Value::Bytes(raw),
                ],
            ) => {
                let order = order.clone().unwrap_or_default();
                if descr != "f8" || order != "<" {
                    return Err(InitStatesError::Dtype {
                        descr: descr.clone(),
                        order,
                    });
                }
                if *fortran {
                    return Err(InitStatesError::FortranOrder);
                }
                let dims = shape
                    .iter()
                    .map(|d| match d {
                        Value::Int(n) => {
                            usize::try_from(*n).map_err(|_negative: std::num::TryFromIntError| {
                                self.malformed("negative dimension")
                            })
                        }
                        _ => Err(self.malformed("a dimension is not an int")),
                    })
                    .collect::<Result<Vec<usize>, _>>()?;
                let [rows, cols] = dims.as_slice() else {
                    return Err(InitStatesError::Rank { dims: dims.len() });
                };
                let needed = rows * cols * 8;
                if raw.len() != needed {
                    return Err(InitStatesError::DataLength {
                        bytes: raw.len(),
                        rows: *rows,
                        cols: *cols,
                        needed,
                    });
                }
                let data = raw
                    .chunks_exact(8)
                    .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                    .collect();
                Ok(Value::Array(InitStates {
                    rows: *rows,
                    cols: *cols,
                    data,
                }))
            }
            _ => Err(self.malformed("BUILD of an object these files do not build")),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The pickle numpy writes for `np.array([[1.5, -2.0]])`, protocol 2,
    /// laid out as LIBERO's files are (same opcodes, same memo slots).
    fn pickle_of(values: &[f64], rows: u8, cols: u8, descr: &str, order: &str) -> Vec<u8> {
        let mut p = vec![0x80, 2];
        p.extend_from_slice(b"cnumpy.core.multiarray\n_reconstruct\nq\x00cnumpy\nndarray\nq\x01K\x00\x85q\x02c_codecs\nencode\nq\x03");
        push_str(&mut p, "b");
        p.extend_from_slice(b"q\x04");
        push_str(&mut p, "latin1");
        p.extend_from_slice(b"q\x05\x86q\x06Rq\x07\x87q\x08Rq\x09(K\x01K");
        p.extend_from_slice(&[rows, b'K', cols]);
        p.extend_from_slice(b"\x86q\x0acnumpy\ndtype\nq\x0b");
        push_str(&mut p, descr);
        p.extend_from_slice(b"q\x0c\x89\x88\x87q\x0dRq\x0e(K\x03");
        push_str(&mut p, order);
        p.extend_from_slice(b"q\x0fNNNJ\xff\xff\xff\xffJ\xff\xff\xff\xffK\x00tq\x10b\x89h\x03");
        let latin1: String = values
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .map(char::from)
            .collect();
        push_str(&mut p, &latin1);
        p.extend_from_slice(b"q\x11h\x05\x86q\x12Rq\x13tq\x14b.");
        p
    }

    fn push_str(p: &mut Vec<u8>, s: &str) {
        p.push(b'X');
        p.extend_from_slice(&(s.len() as u32).to_le_bytes());
        p.extend_from_slice(s.as_bytes());
    }

    #[test]
    fn reads_a_small_array() -> anyhow::Result<()> {
        let a = from_pickle(&pickle_of(
            &[1.5, -2.0, 0.0, 1e-300, 200.25, -0.0],
            2,
            3,
            "f8",
            "<",
        ))?;
        assert_eq!((a.rows(), a.cols()), (2, 3));
        assert_eq!(a.row(0), &[1.5, -2.0, 0.0]);
        assert_eq!(a.row(1), &[1e-300, 200.25, -0.0]);
        Ok(())
    }

    #[test]
    fn refuses_other_dtypes_byte_orders_and_lengths() {
        let err = |p: Vec<u8>| {
            from_pickle(&p)
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default()
        };
        assert!(err(pickle_of(&[1.0, 2.0], 1, 2, "f4", "<")).starts_with("dtype f4"));
        assert!(err(pickle_of(&[1.0, 2.0], 1, 2, "f8", ">")).contains("byte order \">\""));
        assert_eq!(
            err(pickle_of(&[1.0, 2.0], 1, 3, "f8", "<")),
            "array data has 16 bytes, its shape 1x3 needs 24"
        );
        let mut truncated = pickle_of(&[1.0], 1, 1, "f8", "<");
        truncated.truncate(40);
        assert!(err(truncated).contains("ends inside an opcode"));
        let mut global = pickle_of(&[1.0], 1, 1, "f8", "<");
        let at = 2 + b"cnumpy.core.multiarray\n_reconstruct\nq\x00c".len();
        global[at..at + 5].copy_from_slice(b"posix");
        assert_eq!(
            err(global),
            "pickle byte 40: global posix.ndarray is not one these files use"
        );
        assert_eq!(
            err(vec![0x80, 2, b'}', b'.']),
            "pickle byte 2: opcode 0x7d is not one these files use"
        );
        assert_eq!(
            err(vec![0x80, 4, b'.']),
            "pickle byte 0: protocol 4, expected 2"
        );
    }

    #[test]
    fn refuses_an_archive_without_a_pickle() {
        let not_zip = from_archive(b"not a zip")
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert_eq!(not_zip, "not a zip archive");
    }
}

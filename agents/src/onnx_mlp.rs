//! A direct evaluator for the ONNX graphs of MLP policies, one observation at a time.
//!
//! Why: on a [64, 64] MLP, a tract plan spends about 40 µs per run on its own
//! machinery (one tensor per node, the state, the shape checks) for about 20 000
//! multiply-adds of arithmetic. The control loop runs one observation per tick,
//! so that overhead is most of the tick. The graphs `taps export` writes are
//! straight lines of dense layers, element-wise arithmetic and activations;
//! [`MlpProgram`] compiles such a graph into preallocated vector steps.
//!
//! It accepts a graph only when every node is one it knows (`Gemm`, `MatMul`
//! with a constant right side, `Add`/`Sub`/`Mul`/`Div`/`Max`/`Min` with
//! broadcasting of a scalar or a per-feature row, `Tanh`, `Relu`, `Sigmoid`,
//! `Neg`, `Identity`, `Flatten`, `Clip`, `Cast` to float32, `Constant`), every weight is a float32
//! initializer, and every activation is one row. Anything else returns the
//! reason, and [`crate::OnnxPolicy`] keeps running tract. The policy also runs
//! both on probe observations at load and keeps tract if they disagree, so an
//! op this module reads wrongly falls back to tract unless it agrees with tract
//! on every probe.

use std::collections::HashMap;
use std::sync::Mutex;

use tract_onnx::pb::{GraphProto, NodeProto, TensorProto};

/// ONNX `TensorProto.DataType` codes this module reads.
const ONNX_FLOAT: i32 = 1;
const ONNX_INT64: i32 = 7;

/// An element-wise binary op.
#[derive(Debug, Clone, Copy, PartialEq)]
enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
    Max,
    Min,
}

impl BinOp {
    fn parse(op: &str) -> Option<Self> {
        Some(match op {
            "Add" => Self::Add,
            "Sub" => Self::Sub,
            "Mul" => Self::Mul,
            "Div" => Self::Div,
            "Max" => Self::Max,
            "Min" => Self::Min,
            _ => return None,
        })
    }

    #[inline]
    fn apply(self, a: f32, b: f32) -> f32 {
        match self {
            Self::Add => a + b,
            Self::Sub => a - b,
            Self::Mul => a * b,
            Self::Div => a / b,
            // ONNX Max/Min propagate NaN; f32::max would drop it.
            Self::Max => {
                if a.is_nan() || b.is_nan() {
                    f32::NAN
                } else {
                    a.max(b)
                }
            }
            Self::Min => {
                if a.is_nan() || b.is_nan() {
                    f32::NAN
                } else {
                    a.min(b)
                }
            }
        }
    }
}

/// An element-wise unary op.
#[derive(Debug, Clone, Copy, PartialEq)]
enum UnOp {
    Tanh,
    Relu,
    Sigmoid,
    Neg,
}

impl UnOp {
    fn parse(op: &str) -> Option<Self> {
        Some(match op {
            "Tanh" => Self::Tanh,
            "Relu" => Self::Relu,
            "Sigmoid" => Self::Sigmoid,
            "Neg" => Self::Neg,
            _ => return None,
        })
    }

    #[inline]
    fn apply(self, x: f32) -> f32 {
        match self {
            Self::Tanh => x.tanh(),
            // NaN stays NaN (as in ONNX), so the policy's finiteness check still sees it.
            Self::Relu => {
                if x > 0.0 || x.is_nan() {
                    x
                } else {
                    0.0
                }
            }
            Self::Sigmoid => 1.0 / (1.0 + (-x).exp()),
            Self::Neg => -x,
        }
    }
}

/// The second operand of a binary step: another activation or a broadcast constant.
#[derive(Debug, Clone)]
enum Operand {
    Slot(usize),
    /// One value for every entry, or one per entry.
    Const(Vec<f32>),
}

/// One step of the program; slots are activation vectors in the scratch buffer.
#[derive(Debug, Clone)]
enum Step {
    /// `out = W x + b` (`W` is `n × k`), with `W` packed by [`pack`].
    Dense {
        x: usize,
        out: usize,
        k: usize,
        packed: Vec<f32>,
        b: Vec<f32>,
    },
    /// `out = a op b`; `swap` puts the operand first (`b op a`).
    Binary {
        op: BinOp,
        a: usize,
        b: Operand,
        swap: bool,
        out: usize,
    },
    Unary {
        op: UnOp,
        x: usize,
        out: usize,
    },
    Clip {
        x: usize,
        lo: f32,
        hi: f32,
        out: usize,
    },
}

/// What a graph name holds while the program is built.
#[derive(Debug, Clone)]
enum Value {
    /// An activation row of `len` entries in slot `slot`.
    Act { slot: usize, len: usize },
    /// A constant: its shape and its entries (row-major).
    Const { shape: Vec<usize>, data: Vec<f32> },
}

/// A compiled MLP graph for one observation; see the module docs.
#[derive(Debug)]
pub(crate) struct MlpProgram {
    steps: Vec<Step>,
    /// Offset and length of each slot in the scratch buffer.
    slots: Vec<(usize, usize)>,
    input: usize,
    output: usize,
    /// The activations; a lock (uncontended in the control loop) keeps `run` `&self`.
    scratch: Mutex<Vec<f32>>,
}

impl Clone for MlpProgram {
    fn clone(&self) -> Self {
        let len = self.scratch_len();
        Self {
            steps: self.steps.clone(),
            slots: self.slots.clone(),
            input: self.input,
            output: self.output,
            scratch: Mutex::new(vec![0.0; len]),
        }
    }
}

fn tensor_f32(t: &TensorProto) -> Result<(Vec<usize>, Vec<f32>), String> {
    let shape: Vec<usize> = t
        .dims
        .iter()
        .map(|&d| usize::try_from(d).map_err(|_| format!("tensor {:?} has dim {d}", t.name)))
        .collect::<Result<_, _>>()?;
    let count = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| format!("tensor {:?} is too large", t.name))?;
    if t.data_location == Some(1) || !t.external_data.is_empty() {
        return Err(format!(
            "tensor {:?} keeps its data outside the file",
            t.name
        ));
    }
    let data: Vec<f32> = match t.data_type {
        ONNX_FLOAT if !t.raw_data.is_empty() => t
            .raw_data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        ONNX_FLOAT => t.float_data.clone(),
        // Integer constants (Clip bounds of old exporters, shapes) are read as floats.
        ONNX_INT64 if !t.raw_data.is_empty() => t
            .raw_data
            .chunks_exact(8)
            .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect(),
        ONNX_INT64 => t.int64_data.iter().map(|&v| v as f32).collect(),
        other => return Err(format!("tensor {:?} has data type {other}", t.name)),
    };
    if data.len() != count {
        return Err(format!(
            "tensor {:?} holds {} values for shape {shape:?}",
            t.name,
            data.len()
        ));
    }
    Ok((shape, data))
}

fn attr_int(node: &NodeProto, name: &str, default: i64) -> i64 {
    node.attribute
        .iter()
        .find(|a| a.name == name)
        .map_or(default, |a| a.i)
}

fn attr_float(node: &NodeProto, name: &str) -> Option<f32> {
    node.attribute.iter().find(|a| a.name == name).map(|a| a.f)
}

/// A constant that broadcasts against a row of `len` entries: its values (one, or `len`).
fn row_broadcast(shape: &[usize], data: &[f32], len: usize) -> Option<Vec<f32>> {
    let leading_ones = shape.len() <= 2 && shape.iter().rev().skip(1).all(|&d| d == 1);
    if !leading_ones {
        return None;
    }
    match data.len() {
        1 => Some(vec![data[0]]),
        n if n == len => Some(data.to_vec()),
        _ => None,
    }
}

struct Builder {
    values: HashMap<String, Value>,
    slots: Vec<(usize, usize)>,
    next: usize,
    steps: Vec<Step>,
}

impl Builder {
    fn slot(&mut self, len: usize) -> usize {
        self.slots.push((self.next, len));
        self.next += len;
        self.slots.len() - 1
    }

    fn get(&self, name: &str) -> Result<&Value, String> {
        self.values
            .get(name)
            .ok_or_else(|| format!("input {name:?} is not defined before its use"))
    }

    fn act(&self, name: &str) -> Result<(usize, usize), String> {
        match self.get(name)? {
            Value::Act { slot, len } => Ok((*slot, *len)),
            Value::Const { .. } => Err(format!(
                "{name:?} is a constant where an activation is expected"
            )),
        }
    }

    fn constant(&self, name: &str) -> Result<(Vec<usize>, Vec<f32>), String> {
        match self.get(name)? {
            Value::Const { shape, data } => Ok((shape.clone(), data.clone())),
            Value::Act { .. } => Err(format!("{name:?} is computed where a constant is expected")),
        }
    }

    fn output(&mut self, node: &NodeProto, value: Value) -> Result<(), String> {
        let name = node
            .output
            .first()
            .ok_or_else(|| format!("{} node has no output", node.op_type))?;
        self.values.insert(name.clone(), value);
        Ok(())
    }

    fn new_act(&mut self, node: &NodeProto, len: usize) -> Result<usize, String> {
        let slot = self.slot(len);
        self.output(node, Value::Act { slot, len })?;
        Ok(slot)
    }

    fn dense(&mut self, node: &NodeProto, gemm: bool) -> Result<(), String> {
        let (x, k) = self.act(&node.input[0])?;
        if k == 0 {
            return Err(format!("{} of an empty row", node.op_type));
        }
        let (shape, data) = self.constant(&node.input[1])?;
        if shape.len() != 2 {
            return Err(format!("{} weight has shape {shape:?}", node.op_type));
        }
        let (trans_a, trans_b, alpha, beta) = if gemm {
            (
                attr_int(node, "transA", 0),
                attr_int(node, "transB", 0),
                attr_float(node, "alpha").unwrap_or(1.0),
                attr_float(node, "beta").unwrap_or(1.0),
            )
        } else {
            (0, 0, 1.0, 1.0)
        };
        if trans_a != 0 {
            return Err("Gemm with transA=1".into());
        }
        // W row-major n × k, one output per row.
        let (rows, cols) = (shape[0], shape[1]);
        let (n, w): (usize, Vec<f32>) = if trans_b != 0 {
            if cols != k {
                return Err(format!("Gemm weight {shape:?} does not take {k} inputs"));
            }
            (rows, data.iter().map(|v| v * alpha).collect())
        } else {
            if rows != k {
                return Err(format!("weight {shape:?} does not take {k} inputs"));
            }
            let mut w = vec![0.0; rows * cols];
            for i in 0..rows {
                for j in 0..cols {
                    w[j * rows + i] = data[i * cols + j] * alpha;
                }
            }
            (cols, w)
        };
        let b = match node.input.get(2).filter(|s| !s.is_empty()) {
            Some(c) if gemm => {
                let (cshape, cdata) = self.constant(c)?;
                let c = row_broadcast(&cshape, &cdata, n)
                    .ok_or_else(|| format!("Gemm bias {cshape:?} does not broadcast to {n}"))?;
                (0..n)
                    .map(|j| beta * c[if c.len() == 1 { 0 } else { j }])
                    .collect()
            }
            _ => vec![0.0; n],
        };
        let out = self.new_act(node, n)?;
        let packed = pack(&w, n, k);
        self.steps.push(Step::Dense {
            x,
            out,
            k,
            packed,
            b,
        });
        Ok(())
    }

    fn binary(&mut self, node: &NodeProto, op: BinOp) -> Result<(), String> {
        if node.input.len() != 2 {
            return Err(format!("{} with {} inputs", node.op_type, node.input.len()));
        }
        let (lhs, rhs) = (
            self.get(&node.input[0])?.clone(),
            self.get(&node.input[1])?.clone(),
        );
        match (lhs, rhs) {
            (
                Value::Const {
                    shape: sa,
                    data: da,
                },
                Value::Const {
                    shape: sb,
                    data: db,
                },
            ) => {
                // Constant folding, for exporters that leave `high - low` in the graph.
                let (shape, data) = if sa == sb {
                    (
                        sa,
                        da.iter().zip(&db).map(|(a, b)| op.apply(*a, *b)).collect(),
                    )
                } else if db.len() == 1 {
                    (sa, da.iter().map(|a| op.apply(*a, db[0])).collect())
                } else if da.len() == 1 {
                    (sb, db.iter().map(|b| op.apply(da[0], *b)).collect())
                } else {
                    return Err(format!("{} of constants {sa:?} and {sb:?}", node.op_type));
                };
                self.output(node, Value::Const { shape, data })
            }
            (Value::Act { slot: a, len: la }, Value::Act { slot: b, len: lb }) => {
                if la != lb {
                    return Err(format!("{} of rows of {la} and {lb}", node.op_type));
                }
                let out = self.new_act(node, la)?;
                self.steps.push(Step::Binary {
                    op,
                    a,
                    b: Operand::Slot(b),
                    swap: false,
                    out,
                });
                Ok(())
            }
            (Value::Act { slot, len }, Value::Const { shape, data })
            | (Value::Const { shape, data }, Value::Act { slot, len }) => {
                let swap = matches!(self.get(&node.input[0])?, Value::Const { .. });
                let c = row_broadcast(&shape, &data, len).ok_or_else(|| {
                    format!(
                        "{} constant {shape:?} does not broadcast to a row of {len}",
                        node.op_type
                    )
                })?;
                let out = self.new_act(node, len)?;
                self.steps.push(Step::Binary {
                    op,
                    a: slot,
                    b: Operand::Const(c),
                    swap,
                    out,
                });
                Ok(())
            }
        }
    }

    fn clip(&mut self, node: &NodeProto) -> Result<(), String> {
        let (x, len) = self.act(&node.input[0])?;
        let bound = |i: usize, attr: &str, default: f32| -> Result<f32, String> {
            match node.input.get(i).filter(|s| !s.is_empty()) {
                Some(name) => {
                    let (_, data) = self.constant(name)?;
                    match data.as_slice() {
                        [v] => Ok(*v),
                        _ => Err(format!("Clip bound {name:?} is not a scalar")),
                    }
                }
                None => Ok(attr_float(node, attr).unwrap_or(default)),
            }
        };
        let lo = bound(1, "min", f32::NEG_INFINITY)?;
        let hi = bound(2, "max", f32::INFINITY)?;
        let out = self.new_act(node, len)?;
        self.steps.push(Step::Clip { x, lo, hi, out });
        Ok(())
    }

    fn node(&mut self, node: &NodeProto) -> Result<(), String> {
        if !node.domain.is_empty() && node.domain != "ai.onnx" {
            return Err(format!("op {} of domain {:?}", node.op_type, node.domain));
        }
        if node.output.len() != 1 {
            return Err(format!(
                "{} node with {} outputs",
                node.op_type,
                node.output.len()
            ));
        }
        if node.input.is_empty() && node.op_type != "Constant" {
            return Err(format!("{} node with no input", node.op_type));
        }
        let op = node.op_type.as_str();
        if let Some(bin) = BinOp::parse(op) {
            return self.binary(node, bin);
        }
        if let Some(un) = UnOp::parse(op) {
            let (x, len) = self.act(&node.input[0])?;
            let out = self.new_act(node, len)?;
            self.steps.push(Step::Unary { op: un, x, out });
            return Ok(());
        }
        match op {
            "Gemm" => self.dense(node, true),
            "MatMul" => self.dense(node, false),
            "Clip" => self.clip(node),
            // A cast to float32 of a float32 row (the exporters' `obs.float()`) changes nothing.
            "Cast" if attr_int(node, "to", 0) == i64::from(ONNX_FLOAT) => {
                let (slot, len) = self.act(&node.input[0])?;
                self.output(node, Value::Act { slot, len })
            }
            "Identity" => {
                let v = self.get(&node.input[0])?.clone();
                self.output(node, v)
            }
            // A (1, k) row flattened from axis 1 is the same row.
            "Flatten" if attr_int(node, "axis", 1) == 1 => {
                let (slot, len) = self.act(&node.input[0])?;
                self.output(node, Value::Act { slot, len })
            }
            "Constant" => {
                let t = node
                    .attribute
                    .iter()
                    .find(|a| a.name == "value")
                    .and_then(|a| a.t.as_ref())
                    .ok_or("Constant without a tensor `value`")?;
                let (shape, data) = tensor_f32(t)?;
                self.output(node, Value::Const { shape, data })
            }
            other => Err(format!("op {other}")),
        }
    }
}

impl MlpProgram {
    /// Compiles `graph` for a `(1, obs_dim)` input and a `(1, action_dim)` output, or says why not.
    pub(crate) fn compile(
        graph: &GraphProto,
        obs_dim: usize,
        action_dim: usize,
    ) -> Result<Self, String> {
        let mut b = Builder {
            values: HashMap::new(),
            slots: Vec::new(),
            next: 0,
            steps: Vec::new(),
        };
        for t in &graph.initializer {
            let (shape, data) = tensor_f32(t)?;
            b.values
                .insert(t.name.clone(), Value::Const { shape, data });
        }
        let initializers: Vec<&str> = graph.initializer.iter().map(|t| t.name.as_str()).collect();
        let inputs: Vec<&str> = graph
            .input
            .iter()
            .map(|v| v.name.as_str())
            .filter(|n| !initializers.contains(n))
            .collect();
        let [input_name] = inputs.as_slice() else {
            return Err(format!("{} graph inputs", inputs.len()));
        };
        let input = b.slot(obs_dim);
        b.values.insert(
            (*input_name).to_string(),
            Value::Act {
                slot: input,
                len: obs_dim,
            },
        );
        for node in &graph.node {
            b.node(node)?;
        }
        let [out] = graph.output.as_slice() else {
            return Err(format!("{} graph outputs", graph.output.len()));
        };
        let (output, len) = b.act(&out.name)?;
        if len != action_dim {
            return Err(format!(
                "the output row has {len} entries, not {action_dim}"
            ));
        }
        let scratch = Mutex::new(vec![0.0; b.next]);
        Ok(Self {
            steps: b.steps,
            slots: b.slots,
            input,
            output,
            scratch,
        })
    }

    fn scratch_len(&self) -> usize {
        self.slots.last().map_or(0, |(o, l)| o + l)
    }

    /// Runs the program on one observation (`obs_dim` entries) into `action`.
    pub(crate) fn run(&self, obs: &[f32], action: &mut [f32]) {
        let mut buf = self.scratch();
        self.run_in(&mut buf, obs, action);
    }

    /// Runs the program on each row of `obs` (`rows × dim`) into `actions` (`rows × width`):
    /// row by row, with the arithmetic of [`Self::run`], so a row's action does not depend on
    /// the batch it came in.
    pub(crate) fn run_rows(&self, obs: &[f32], dim: usize, actions: &mut [f32], width: usize) {
        let mut buf = self.scratch();
        for (o, a) in obs.chunks_exact(dim).zip(actions.chunks_exact_mut(width)) {
            self.run_in(&mut buf, o, a);
        }
    }

    fn scratch(&self) -> std::sync::MutexGuard<'_, Vec<f32>> {
        // A poisoned lock only means another thread panicked mid-run; every run rewrites the slots.
        self.scratch.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn run_in(&self, buf: &mut [f32], obs: &[f32], action: &mut [f32]) {
        let (io, il) = self.slots[self.input];
        buf[io..io + il].copy_from_slice(&obs[..il]);
        for step in &self.steps {
            match step {
                Step::Dense {
                    x,
                    out,
                    k,
                    packed,
                    b,
                } => {
                    let ((xo, _), (oo, ol)) = (self.slots[*x], self.slots[*out]);
                    // Slots are laid out in the order they were made, so the input lies below.
                    let (lo, hi) = buf.split_at_mut(oo);
                    dense(packed, b, &lo[xo..xo + k], &mut hi[..ol]);
                }
                Step::Binary {
                    op,
                    a,
                    b,
                    swap,
                    out,
                } => {
                    let ((ao, _), (oo, ol)) = (self.slots[*a], self.slots[*out]);
                    for j in 0..ol {
                        let lhs = buf[ao + j];
                        let rhs = match b {
                            Operand::Slot(s) => buf[self.slots[*s].0 + j],
                            Operand::Const(c) => c[if c.len() == 1 { 0 } else { j }],
                        };
                        buf[oo + j] = if *swap {
                            op.apply(rhs, lhs)
                        } else {
                            op.apply(lhs, rhs)
                        };
                    }
                }
                Step::Unary { op, x, out } => {
                    let ((xo, _), (oo, ol)) = (self.slots[*x], self.slots[*out]);
                    for j in 0..ol {
                        buf[oo + j] = op.apply(buf[xo + j]);
                    }
                }
                Step::Clip { x, lo, hi, out } => {
                    let ((xo, _), (oo, ol)) = (self.slots[*x], self.slots[*out]);
                    for j in 0..ol {
                        let v = buf[xo + j];
                        // ONNX Clip keeps NaN; f32::clamp would too, but it panics if lo > hi.
                        buf[oo + j] = if v < *lo {
                            *lo
                        } else if v > *hi {
                            *hi
                        } else {
                            v
                        };
                    }
                }
            }
        }
        let (oo, ol) = self.slots[self.output];
        action[..ol].copy_from_slice(&buf[oo..oo + ol]);
    }
}

/// Output neurons per block of packed weights: one block's sums stay in registers while the
/// inputs stream past, and each sum adds its terms in input order, in f32 (no fused
/// multiply-add, so every x86-64 build gives the same bits).
const BLOCK: usize = 16;

/// Packs a row-major `n × k` weight matrix block by block: for each block of [`BLOCK`]
/// outputs, input by input, the block's [`BLOCK`] weights (zero past `n`).
fn pack(w: &[f32], n: usize, k: usize) -> Vec<f32> {
    let blocks = n.div_ceil(BLOCK);
    let mut packed = vec![0.0; blocks * k * BLOCK];
    for (j, row) in w.chunks_exact(k).enumerate() {
        let (blk, lane) = (j / BLOCK, j % BLOCK);
        for (i, &v) in row.iter().enumerate() {
            packed[(blk * k + i) * BLOCK + lane] = v;
        }
    }
    packed
}

/// `out = W x + b` on weights from [`pack`].
#[inline]
fn dense(packed: &[f32], b: &[f32], x: &[f32], out: &mut [f32]) {
    let k = x.len();
    for ((wb, ob), bb) in packed
        .chunks_exact(k * BLOCK)
        .zip(out.chunks_mut(BLOCK))
        .zip(b.chunks(BLOCK))
    {
        let mut acc = [0f32; BLOCK];
        for (w, &xi) in wb.chunks_exact(BLOCK).zip(x) {
            for l in 0..BLOCK {
                acc[l] += w[l] * xi;
            }
        }
        for ((o, a), c) in ob.iter_mut().zip(acc).zip(bb) {
            *o = a + c;
        }
    }
}

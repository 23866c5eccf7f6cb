#!/usr/bin/env python3
"""One monitor tick of a Foresight float model in ONNX Runtime, f32 and int8 (dynamic per-channel
quantization), one thread: the peers row of `foresight bench-peers`.

The float model (`model.json`, export's FloatModel) is written as four ONNX graphs with the `onnx`
package -- prior (condition -> prior head), step (decoder + policy LSTM step + head), kNN scores
(normalised queries x bank) and the bidirectional classifier (unrolled over the window) -- and the
imagination is driven step by step from Python as a user would: mode picks, z sampling, window
shifts and the top-k in numpy between the graph calls, all inside the timed tick.

usage: peers_onnx.py --model model.json --inputs peers-inputs.json --ticks 10
Prints one line per variant: `peer onnxruntime-f32 median_ms=... min_ms=... ticks=...`.
Needs numpy, onnx, onnxruntime (exit status 3 with a message when absent).
"""

import argparse
import json
import os
import sys
import tempfile
import time

try:
    import numpy as np
    import onnx
    from onnx import TensorProto, helper, numpy_helper
    import onnxruntime as ort
    from onnxruntime.quantization import QuantType, quantize_dynamic
except ImportError as e:  # the caller reports the skip
    print(f"skip: {e}", file=sys.stderr)
    sys.exit(3)

OPSET = 17


class Graph:
    """A tiny builder: initializers, nodes, fresh names."""

    def __init__(self):
        self.nodes, self.inits, self.n = [], [], 0

    def name(self, p="t"):
        self.n += 1
        return f"{p}{self.n}"

    def const(self, arr):
        nm = self.name("w")
        self.inits.append(numpy_helper.from_array(np.asarray(arr, dtype=np.float32), nm))
        return nm

    def op(self, kind, inputs, n_out=1, **attrs):
        outs = [self.name() for _ in range(n_out)]
        self.nodes.append(helper.make_node(kind, inputs, outs, **attrs))
        return outs[0] if n_out == 1 else outs

    def linear(self, lin, x):
        w = np.array(lin["weight"], dtype=np.float32).reshape(lin["out_dim"], lin["in_dim"]).T
        return self.op("Add", [self.op("MatMul", [x, self.const(w)]), self.const(lin["bias"])])

    def mlp(self, layers, x, relu_last=False):
        for i, lin in enumerate(layers):
            x = self.linear(lin, x)
            if i + 1 < len(layers) or relu_last:
                x = self.op("Relu", [x])
        return x

    def lstm_step(self, layer, x, h, c):
        hs = layer["hidden"]
        wih = np.array(layer["w_ih"], dtype=np.float32).reshape(4 * hs, layer["in_dim"]).T
        whh = np.array(layer["w_hh"], dtype=np.float32).reshape(4 * hs, hs).T
        b = np.array(layer["b_ih"], dtype=np.float32) + np.array(layer["b_hh"], dtype=np.float32)
        g = self.op("Add", [self.op("MatMul", [x, self.const(wih)]), self.op("MatMul", [h, self.const(whh)])])
        g = self.op("Add", [g, self.const(b)])
        i, f, gg, o = self.op("Split", [g, self.const_i64([hs] * 4)], n_out=4, axis=1)
        i, f, o = (self.op("Sigmoid", [v]) for v in (i, f, o))
        gg = self.op("Tanh", [gg])
        c2 = self.op("Add", [self.op("Mul", [f, c]), self.op("Mul", [i, gg])])
        h2 = self.op("Mul", [o, self.op("Tanh", [c2])])
        return h2, c2

    def const_i64(self, arr):
        nm = self.name("i")
        self.inits.append(numpy_helper.from_array(np.asarray(arr, dtype=np.int64), nm))
        return nm

    def save(self, path, inputs, outputs):
        vi = lambda n, s: helper.make_tensor_value_info(n, TensorProto.FLOAT, s)
        g = helper.make_graph(
            self.nodes, "g", [vi(n, s) for n, s in inputs], [vi(n, None) for n in outputs], self.inits
        )
        m = helper.make_model(g, opset_imports=[helper.make_opsetid("", OPSET)])
        m.ir_version = 8
        onnx.save(m, path)


def rename(g, src, dst):
    g.nodes.append(helper.make_node("Identity", [src], [dst]))


def build(model, bank, d, out_dir):
    dy, pol, cls = model["dynamics"], model["policy"], model["classifier"]
    e, a, h = d["latent"], d["action"], dy["history"]
    paths = {}

    g = Graph()
    emb = g.linear(dy["action_embed"], "a_cond")
    cond = g.op("Concat", ["window", emb], axis=1)
    rename(g, cond, "cond")
    rename(g, g.linear(dy["prior_head"], g.mlp(dy["prior"], cond, relu_last=True)), "prior")
    paths["prior"] = os.path.join(out_dir, "prior.onnx")
    g.save(paths["prior"], [("window", ["n", h * e]), ("a_cond", ["n", a])], ["cond", "prior"])

    g = Graph()
    x = g.op("Relu", [g.linear(dy["decoder_in"], g.op("Concat", ["cond", "z"], axis=1))])
    for blk in dy["decoder_blocks"]:
        r = g.op("Relu", [g.linear(blk["second"], g.op("Relu", [g.linear(blk["first"], x)]))])
        n = blk["norm"]
        x = g.op("LayerNormalization", [g.op("Add", [x, r]), g.const(n["gamma"]), g.const(n["beta"])],
                 axis=-1, epsilon=float(n["eps"]))
    nxt = g.linear(dy["decoder_out"], x)
    rename(g, nxt, "next")
    xin, ins, outs = nxt, [("cond", ["n", (h + 1) * e]), ("z", ["n", dy["z_dim"]])], ["next"]
    for li, layer in enumerate(pol["lstm"]):
        ins += [(f"h{li}", ["n", layer["hidden"]]), (f"c{li}", ["n", layer["hidden"]])]
        h2, c2 = g.lstm_step(layer, xin, f"h{li}", f"c{li}")
        rename(g, h2, f"h{li}_out")
        rename(g, c2, f"c{li}_out")
        outs += [f"h{li}_out", f"c{li}_out"]
        xin = h2
    rename(g, g.linear(pol["head"], xin), "policy")
    outs.append("policy")
    paths["step"] = os.path.join(out_dir, "step.onnx")
    g.save(paths["step"], ins, outs)

    g = Graph()
    bn = bank / np.maximum(np.linalg.norm(bank, axis=1, keepdims=True), 1e-12)
    rename(g, g.op("MatMul", ["queries", g.const(bn.T)]), "cos")
    paths["knn"] = os.path.join(out_dir, "knn.onnx")
    g.save(paths["knn"], [("queries", ["n", e])], ["cos"])

    g = Graph()
    w = cls["window"]
    xs = [g.op("Gather", ["windows", g.const_i64(t)], axis=0) for t in range(w)]
    feat = None
    for fl, bl in zip(cls["forward"], cls["backward"]):
        res = []
        for layer, order in ((fl, range(w)), (bl, reversed(range(w)))):
            zero = f"zeros{layer['hidden']}"  # the zero initial state, an input
            hh, cc, outs_t = zero, zero, [None] * w
            for t in order:
                hh, cc = g.lstm_step(layer, xs[t], hh, cc)
                outs_t[t] = hh
            res.append(outs_t)
        feat = (res[0][w - 1], res[1][0])
        xs = [g.op("Concat", [res[0][t], res[1][t]], axis=1) for t in range(w)]
    rename(g, g.mlp(cls["head"], g.op("Concat", list(feat), axis=1)), "logits")
    paths["classifier"] = os.path.join(out_dir, "classifier.onnx")
    hidden = sorted({layer["hidden"] for layer in cls["forward"] + cls["backward"]})
    g.save(paths["classifier"], [("windows", [w, "n", e + a])] + [(f"zeros{hs}", ["n", hs]) for hs in hidden],
           ["logits"])
    return paths


def pick(logits, rng):
    p = np.exp(logits - logits.max(axis=1, keepdims=True))
    cdf = np.cumsum(p, axis=1)
    u = rng.random((logits.shape[0], 1)) * cdf[:, -1:]
    return np.minimum((cdf < u).sum(axis=1), logits.shape[1] - 1)


def tick(s, model, d, inp, rng):
    dy, pol = model["dynamics"], model["policy"]
    n, l, e, a, h = d["futures"], d["horizon"], d["latent"], d["action"], dy["history"]
    m, zd, pm = dy["prior_modes"], dy["z_dim"], pol["modes"]
    window = np.repeat(np.asarray(inp["window"], np.float32).reshape(1, h * e), n, axis=0)
    a_cond = np.repeat(np.asarray(inp["action"], np.float32).reshape(1, a), n, axis=0)
    states = {}
    for li, layer in enumerate(pol["lstm"]):
        states[f"h{li}"] = np.zeros((n, layer["hidden"]), np.float32)
        states[f"c{li}"] = np.zeros((n, layer["hidden"]), np.float32)
    pairs = []
    rows = np.arange(n)
    for k in range(l):
        cond, prior = s["prior"].run(None, {"window": window, "a_cond": a_cond})
        mode = pick(prior[:, :m], rng)
        means = prior[:, m:m + m * zd].reshape(n, m, zd)[rows, mode]
        std_raw = prior[:, m + m * zd:].reshape(n, m, zd)[rows, mode]
        std = np.logaddexp(0.0, std_raw) + 1e-4
        z = (means + std * rng.standard_normal((n, zd))).astype(np.float32)
        out = s["step"].run(None, {"cond": cond, "z": z, **states})
        nxt, pol_raw = out[0], out[-1]
        for li in range(len(pol["lstm"])):
            states[f"h{li}"], states[f"c{li}"] = out[1 + 2 * li], out[2 + 2 * li]
        pmode = pick(pol_raw[:, 2 * pm * a:], rng)
        a_cond = np.tanh(pol_raw[:, :pm * a].reshape(n, pm, a)[rows, pmode]).astype(np.float32)
        window = np.concatenate([window[:, e:], nxt], axis=1)
        pairs.append(np.concatenate([nxt, a_cond], axis=1))
    q = nxt / np.maximum(np.linalg.norm(nxt, axis=1, keepdims=True), 1e-12)
    cos = s["knn"].run(None, {"queries": q.astype(np.float32)})[0]
    kk = d["knn_k"]
    top = np.partition(cos, cos.shape[1] - kk, axis=1)[:, -kk:]
    ood = float(np.mean(2.0 - 2.0 * top))
    real = np.asarray(inp["real_pairs"], np.float32).reshape(-1, e + a)
    wins = [np.repeat(r.reshape(1, -1), n, axis=0) for r in real] + pairs[: d["lookahead"]]
    cls = model["classifier"]
    zeros = {f"zeros{l['hidden']}": np.zeros((n, l["hidden"]), np.float32) for l in cls["forward"] + cls["backward"]}
    logits = s["classifier"].run(None, {"windows": np.stack(wins, axis=0), **zeros})[0]
    return ood, float(np.mean(logits.argmax(axis=1) == 1))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True)
    ap.add_argument("--inputs", required=True)
    ap.add_argument("--ticks", type=int, default=10)
    args = ap.parse_args()
    model = json.load(open(args.model))
    inp = json.load(open(args.inputs))
    d = inp["dims"]
    bank = np.asarray(inp["bank"], np.float32).reshape(-1, d["latent"])
    with tempfile.TemporaryDirectory() as tmp:
        paths = build(model, bank, d, tmp)
        qpaths = {}
        for k, p in paths.items():
            qpaths[k] = p.replace(".onnx", ".int8.onnx")
            quantize_dynamic(p, qpaths[k], per_channel=True, weight_type=QuantType.QInt8)
        for name, ps in (("onnxruntime-f32", paths), ("onnxruntime-int8", qpaths)):
            so = ort.SessionOptions()
            so.intra_op_num_threads = 1
            so.inter_op_num_threads = 1
            so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
            s = {k: ort.InferenceSession(p, so, providers=["CPUExecutionProvider"]) for k, p in ps.items()}
            rng = np.random.default_rng(1)
            for _ in range(2):
                tick(s, model, d, inp, rng)
            times = []
            for _ in range(max(args.ticks, 3)):
                t0 = time.thread_time_ns()
                tick(s, model, d, inp, rng)
                times.append((time.thread_time_ns() - t0) / 1e6)
            times.sort()
            print(f"peer {name} median_ms={times[len(times) // 2]:.3f} min_ms={times[0]:.3f} ticks={len(times)} "
                  f"onnxruntime={ort.__version__}")
            sys.stdout.flush()


if __name__ == "__main__":
    main()

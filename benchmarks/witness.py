"""Witness throughput beside the device's own matmul ceiling, and its numerical error.

    python benchmarks/witness.py --n 50000 --m 1250 12000 --d 393 --out benchmarks/results

For each expert-set size M it times f(z) over z = the N policy pairs against the N
policy pairs and the M expert pairs (the GMMIL cost: N·(N+M) kernel evaluations), at
each matmul precision, and reports pairs/s and the achieved FLOP/s of the distance
products (2·N·(N+M)·D) as a fraction of a large square matmul measured in the same
run at the same precision. The error columns compare 512 witness values with a float64
NumPy reference, and the random-Fourier-feature approximation with the exact witness.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np
from common import best_time, script_parser, write_result

from gmmil_jax import kernels
from gmmil_jax.runs import environment_info


def matmul_ceiling(size: int, precision: str, repeats: int) -> float:
    a = jax.random.normal(jax.random.PRNGKey(0), (size, size), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (size, size), jnp.float32)
    f = jax.jit(lambda a, b: jnp.dot(a, b, precision=precision))
    return 2.0 * size**3 / best_time(f, a, b, repeats=repeats)


def reference_witness(z, x, y, bw):
    z, x, y = (np.asarray(a, np.float64) for a in (z, x, y))

    def ksum(a, b):
        d = (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T
        d = np.maximum(d, 0)
        return sum(np.exp(-d / s) for s in bw).sum(1)

    return ksum(z, x) / x.shape[0] - ksum(z, y) / y.shape[0]


def main() -> None:
    p = script_parser(__doc__)
    p.add_argument("--n", type=int, default=50_000, help="policy pairs N")
    p.add_argument("--m", type=int, nargs="+", default=[1250, 12_000], help="expert pairs M")
    p.add_argument("--d", type=int, default=393, help="feature dimension D (humanoid: 376 + 17)")
    p.add_argument("--block", type=int, nargs="+", default=[2048], help="block sizes to try")
    p.add_argument(
        "--precision", nargs="+", default=["highest", "default"], help="matmul precisions"
    )
    p.add_argument(
        "--ceiling-size", type=int, default=8192, help="square matmul size for the ceiling"
    )
    p.add_argument("--rff-features", type=int, nargs="+", default=[1024, 4096])
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    info = environment_info()
    key = jax.random.PRNGKey(0)
    kx, ky = jax.random.split(key)
    x = jax.random.normal(kx, (args.n, args.d), jnp.float32)
    ceilings = {pr: matmul_ceiling(args.ceiling_size, pr, args.repeats) for pr in args.precision}
    rows = []
    for m in args.m:
        y = jax.random.normal(ky, (m, args.d), jnp.float32) * 1.1 + 0.1
        bw = jnp.array([2.0 * args.d, 0.5 * args.d], jnp.float32)
        ref = reference_witness(x[:512], x, y, np.asarray(bw))
        for pr in args.precision:
            for block in args.block:
                f = jax.jit(
                    lambda z, x, y: kernels.witness(z, x, y, bw, block_size=block, precision=pr)
                )
                t = best_time(f, x, x, y, repeats=args.repeats)
                pairs = args.n * (args.n + m)
                flops = 2.0 * pairs * args.d
                got = np.asarray(f(x[:512], x, y))
                rel = float(np.max(np.abs(got - ref)) / np.max(np.abs(ref)))
                row = dict(
                    n=args.n,
                    m=m,
                    d=args.d,
                    precision=pr,
                    block=block,
                    seconds=t,
                    pairs_per_s=pairs / t,
                    flops_per_s=flops / t,
                    ceiling_flops_per_s=ceilings[pr],
                    fraction_of_ceiling=flops / t / ceilings[pr],
                    max_rel_error_vs_float64=rel,
                )
                rows.append(row)
                print(
                    f"N={args.n} M={m:<6} {pr:<8} block {block:<5} {t * 1e3:9.1f} ms  "
                    f"{pairs / t:.3e} pairs/s  {flops / t / 1e12:7.2f} TFLOP/s = "
                    f"{100 * row['fraction_of_ceiling']:.0f}% of {ceilings[pr] / 1e12:.1f}  rel.err {rel:.1e}"
                )
        for nf in args.rff_features:
            params = kernels.rff_params(jax.random.PRNGKey(5), args.d, bw, nf)
            g = jax.jit(lambda z, x, y: kernels.rff_witness(z, x, y, params))
            t = best_time(g, x, x, y, repeats=args.repeats)
            approx = np.asarray(g(x[:512], x, y))
            rel = float(np.max(np.abs(approx - ref)) / np.max(np.abs(ref)))
            rows.append(
                dict(
                    n=args.n,
                    m=m,
                    d=args.d,
                    method="rff",
                    features=nf,
                    seconds=t,
                    max_rel_error_vs_exact=rel,
                )
            )
            print(
                f"N={args.n} M={m:<6} RFF F={nf:<5} {t * 1e3:9.1f} ms  rel.err vs exact {rel:.2e}"
            )
    write_result(args.out, "witness", info, args, ceilings=ceilings, results=rows)


if __name__ == "__main__":
    main()

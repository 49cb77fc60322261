"""The JAX side of `scripts/bench_critic_step.sh`: one critic update in JAX on one CPU core.

The work is that of `bopah bench critic-step`: a ReLU MLP `in -> hidden -> hidden -> 1` fitted
to a fixed random batch by squared error with AdamW (learning rate 3e-4), the update jitted
once and then timed over `--steps` steps, `--repeats` times. Prints one JSON object with the
median steps per second, so the shell script can put it beside the Rust figure.

    python3 -m venv .peer-venv && .peer-venv/bin/pip install jax optax
    taskset -c 0 .peer-venv/bin/python bench/peers/jax_critic_step.py --in-dim 23 --hidden 100 --batch 64
"""
import argparse
import json
import os
import statistics
import time

# One thread for XLA's CPU backend, as the Rust side runs on one.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402


def init_mlp(key, sizes):
    """He-style scaled normal weights and zero biases for consecutive layer sizes."""
    params = []
    for k, (fan_in, fan_out) in zip(jax.random.split(key, len(sizes) - 1), zip(sizes[:-1], sizes[1:])):
        params.append({"w": jax.random.normal(k, (fan_in, fan_out)) / jnp.sqrt(fan_in), "b": jnp.zeros(fan_out)})
    return params


def mlp(params, x):
    *hidden, last = params
    for layer in hidden:
        x = jax.nn.relu(x @ layer["w"] + layer["b"])
    return x @ last["w"] + last["b"]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--in-dim", type=int, default=23)
    ap.add_argument("--hidden", type=int, default=100)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    k_params, k_x, k_y = jax.random.split(jax.random.PRNGKey(args.seed), 3)
    params = init_mlp(k_params, [args.in_dim, args.hidden, args.hidden, 1])
    inputs = jax.random.normal(k_x, (args.batch, args.in_dim))
    targets = jax.random.normal(k_y, (args.batch, 1))
    optimiser = optax.adamw(3e-4)
    opt_state = optimiser.init(params)

    def loss(p):
        return jnp.mean((mlp(p, inputs) - targets) ** 2)

    @jax.jit
    def update(p, s):
        value, grads = jax.value_and_grad(loss)(p)
        updates, s = optimiser.update(grads, s, p)
        return optax.apply_updates(p, updates), s, value

    params, opt_state, value = update(params, opt_state)  # compile outside the timing
    jax.block_until_ready(value)
    rates = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        for _ in range(args.steps):
            params, opt_state, value = update(params, opt_state)
        jax.block_until_ready(value)
        rates.append(args.steps / (time.perf_counter() - start))
    print(json.dumps({
        "peer": "jax",
        "jax_version": jax.__version__,
        "in_dim": args.in_dim,
        "hidden": args.hidden,
        "batch": args.batch,
        "steps": args.steps,
        "steps_per_second": rates,
        "median_steps_per_second": statistics.median(rates),
        "final_loss": float(value),
    }))


if __name__ == "__main__":
    main()

"""PnP injection in the UNet: captured conv2 outputs and attn1 query/key equal torch forward hooks;
overwrite semantics (identical streams, independence when off, in-batch == precomputed features,
traced gates without recompiling); bad site names."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch
from diffusers import UNet2DConditionModel

from sculptjax.errors import ConfigError
from sculptjax.models.injection import Injection, InjectionPlan
from sculptjax.models.load_unet import load_unet
from test_unet_common import SDXL_SMALL, nchw, nhwc, perturb_, rel_err, sdxl_inputs, torch_added
from tests.models.fast_compile import jit


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """(torch UNet, our module, params, site names, one jitted apply, its trace log).

    Every test calls the same jitted apply, so a plan and batch size used by several tests compiles
    once; the log records each trace (the gates test checks that flipping a gate adds none)."""
    torch.manual_seed(0)
    tm = perturb_(UNet2DConditionModel(**SDXL_SMALL))
    d = tmp_path_factory.mktemp("unet_inj")
    tm.save_pretrained(d)
    module, params = load_unet(d)
    sites = module.site_names()
    traces = []

    def apply(params, x, t, ctx, added, inj):
        traces.append(None if inj is None else inj.plan)
        return module.apply({"params": params}, x, t, ctx, added_cond=added, injection=inj)

    return tm, module, params, sites, jit(apply), traces


def _shared_plan(sites):
    """The plan without capture (injection computes the source's values alone), shared by tests."""
    return InjectionPlan(sites["resnets"][:2], sites["attentions"])


def _general_plan(sites):
    """The same sites with capture (the targets' tensors are overwritten), shared by tests."""
    return InjectionPlan(sites["resnets"][:2], sites["attentions"], capture=True)


def _mod(tm, name):
    m = tm
    for part in name.split("."):
        m = m[int(part)] if part.isdigit() else getattr(m, part)
    return m


def test_site_names_cover_official_plan(model):
    _, module, _, sites, _, _ = model
    assert sites["resnets"][:3] == ("up_blocks.0.resnets.0", "up_blocks.0.resnets.1", "up_blocks.1.resnets.0")
    # transformer depths reversed on the up path: up block 0 has 2 resnets x 2 layers, block 1 2 x 1
    assert len(sites["attentions"]) == 2 * 2 + 2 * 1
    assert "up_blocks.0.attentions.1.transformer_blocks.1.attn1" in sites["attentions"]
    assert "up_blocks.1.attentions.1.transformer_blocks.1.attn1" not in sites["attentions"]


def test_captured_match_torch_hooks(model, rng):
    tm, module, params, sites, f, _ = model
    plan = InjectionPlan(sites["resnets"], sites["attentions"], capture=True)
    x, t, ctx, added = sdxl_inputs(rng, 3, 8, 8, SDXL_SMALL)
    out, cap = f(params, x, t, ctx, added, Injection(plan))
    ref, hooks = {}, []
    for name in sites["resnets"]:
        hooks.append(_mod(tm, name).conv2.register_forward_hook(
            lambda m, i, o, n=name: ref.__setitem__(n, nhwc(o))))
    for name in sites["attentions"]:
        for proj in ("to_q", "to_k"):
            hooks.append(getattr(_mod(tm, name), proj).register_forward_hook(
                lambda m, i, o, n=f"{name}.{proj}": ref.__setitem__(n, o.detach().numpy())))
    with torch.no_grad():
        tout = tm(nchw(x), torch.from_numpy(t), torch.from_numpy(ctx), added_cond_kwargs=torch_added(added)).sample
    for h in hooks:
        h.remove()
    assert set(cap) == set(ref) and len(cap) == len(sites["resnets"]) + 2 * len(sites["attentions"])
    for k in ref:
        assert cap[k].shape == ref[k].shape, k
        assert rel_err(cap[k], ref[k]) <= 1e-4, k
    assert rel_err(out, nhwc(tout)) <= 1e-4


def _inputs(rng, same: bool):
    x, t, ctx, added = sdxl_inputs(rng, 3, 8, 8, SDXL_SMALL)
    t = np.full(3, t[0], np.float32)
    if same:
        x, ctx = np.repeat(x[:1], 3, 0), np.repeat(ctx[:1], 3, 0)
        added = {k: np.repeat(v[:1], 3, 0) for k, v in added.items()}
    return x, t, ctx, added


def test_identical_streams_and_independence(model, rng):
    _, module, params, sites, f, _ = model
    plan = _shared_plan(sites)
    on, off = jnp.asarray(True), jnp.asarray(False)
    x, t, ctx, added = _inputs(rng, same=True)
    out = f(params, x, t, ctx, added, Injection(plan, on, on))
    np.testing.assert_allclose(out[1], out[0], rtol=0, atol=1e-5)
    np.testing.assert_allclose(out[2], out[0], rtol=0, atol=1e-5)
    # off: each element as if alone; and equal to running without any injection argument
    x, t, ctx, added = _inputs(rng, same=False)
    out_off = f(params, x, t, ctx, added, Injection(plan, off, off))
    plain = f(params, x, t, ctx, added, None)
    # the gated and the plain UNet are compiled apart (lax.cond branches fuse differently): float32
    # agreement of O(1) outputs through a few dozen layers, as for the batch positions above
    np.testing.assert_allclose(out_off, plain, rtol=0, atol=1e-5)
    for b in range(3):
        # a capture-only pass leaves the output as it is (test_captured_match_torch_hooks); this one
        # is the batch-1 program the precomputed-features test compiles too
        alone, _ = f(params, x[b:b + 1], t[b:b + 1], ctx[b:b + 1], {k: v[b:b + 1] for k, v in added.items()},
                     Injection(_general_plan(sites)))
        assert rel_err(out_off[b], alone[0]) <= 1e-5
    # on, different inputs: the source row is untouched, the target rows change
    out_on = f(params, x, t, ctx, added, Injection(plan, on, on))
    assert rel_err(out_on[0], plain[0]) <= 1e-5
    assert rel_err(out_on[1], plain[1]) > 1e-3 and rel_err(out_on[2], plain[2]) > 1e-3
    # only one group on: different from both
    out_res = f(params, x, t, ctx, added, Injection(plan, on, off))
    assert rel_err(out_res[1], out_on[1]) > 1e-4 and rel_err(out_res[1], plain[1]) > 1e-4


def test_in_batch_equals_precomputed_features(model, rng):
    _, module, params, sites, f, _ = model
    plan = _general_plan(sites)
    x, t, ctx, added = _inputs(rng, same=False)
    on = jnp.asarray(True)
    out, cap = f(params, x, t, ctx, added, Injection(plan, on, on))
    sl = lambda a, s: {k: v[s] for k, v in a.items()}  # noqa: E731
    _, src_feats = f(params, x[:1], t[:1], ctx[:1], sl(added, slice(0, 1)), Injection(plan))
    # a 2-stream layout [uncond, cond] with both streams targets and the source from an earlier pass
    plan2 = InjectionPlan(plan.resnets, plan.attentions, capture=False, n_streams=3, source=0, targets=(1, 2))
    out2 = f(params, x, t, ctx, added, Injection(plan2, on, on, features=src_feats))
    assert rel_err(out2, out) <= 1e-5
    for k in src_feats:  # captured values are pre-injection: the source row equals the source pass
        assert rel_err(cap[k][:1], src_feats[k]) <= 1e-5


def test_source_only_shortcuts_equal_overwriting(model, rng):
    # Without capture, injection computes what it injects for the source alone (attention weights
    # once for all streams, a resnet's residual branch on the source chunk; lax.cond on the gate);
    # with capture it overwrites the targets' q, k and conv2 outputs. Both must give the same
    # outputs, gates on and off, and under vmap of the gates.
    _, module, params, sites, f, _ = model
    x, t, ctx, added = _inputs(rng, same=False)
    shared, general = _shared_plan(sites), _general_plan(sites)
    for g in (True, False):
        gate = jnp.asarray(g)
        a = f(params, x, t, ctx, added, Injection(shared, gate, gate))
        b, _ = f(params, x, t, ctx, added, Injection(general, gate, gate))
        assert rel_err(a, b) <= 1e-5, g
    gates = jnp.asarray([True, False])
    vm = jit(jax.vmap(lambda p, x, t, ctx, added, g: module.apply(
        {"params": p}, x, t, ctx, added_cond=added, injection=Injection(shared, g, g)),
        in_axes=(None,) * 5 + (0,)))(params, x, t, ctx, added, gates)
    for i, g in enumerate((True, False)):
        ref, _ = f(params, x, t, ctx, added, Injection(general, jnp.asarray(g), jnp.asarray(g)))
        assert rel_err(vm[i], ref) <= 1e-5


def test_gates_are_traced_no_recompile(model, rng):
    _, module, params, sites, f, traces = model
    plan = _shared_plan(sites)
    x, t, ctx, added = _inputs(rng, same=False)
    a = f(params, x, t, ctx, added, Injection(plan, jnp.asarray(True), jnp.asarray(True)))
    n = len(traces)
    b = f(params, x, t, ctx, added, Injection(plan, jnp.asarray(False), jnp.asarray(False)))
    assert len(traces) == n and rel_err(a[1], b[1]) > 1e-4  # the other gate value traced nothing

    def scan(p, x, t, ctx, added, gates):
        def body(carry, g):
            return carry, module.apply({"params": p}, x, t, ctx, added_cond=added,
                                       injection=Injection(InjectionPlan(sites["resnets"][:1]), g, g))[1, 0, 0, 0]
        return jax.lax.scan(body, 0, gates)[1]
    ys = jit(scan)(params, x, t, ctx, added, jnp.asarray([True, False]))
    assert float(ys[0]) != float(ys[1])


def test_bad_names_and_layout(model, rng):
    _, module, params, sites, _, _ = model
    x, t, ctx, added = _inputs(rng, same=False)
    with pytest.raises(ConfigError, match="up_blocks.9.resnets.0"):
        module.apply({"params": params}, x, t, ctx, added_cond=added,
                     injection=Injection(InjectionPlan(("up_blocks.9.resnets.0",))))
    with pytest.raises(ConfigError, match="attn1"):
        InjectionPlan((), ("up_blocks.0.attentions.0.transformer_blocks.0.attn2",))
    with pytest.raises(ConfigError, match="multiple"):
        module.apply({"params": params}, x[:2], t[:2], ctx[:2], added_cond={k: v[:2] for k, v in added.items()},
                     injection=Injection(InjectionPlan(sites["resnets"][:1]), jnp.asarray(True), None))

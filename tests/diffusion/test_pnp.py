"""PnP sampler: injection gates, tau boundary, the tau = all / none limits, one compilation, vmap.

The parity test against a diffusers reference (hooks + attention processors) is in
test_pnp_parity.py; these use the stand-in model function of standin.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sculptjax.diffusion.ddim import ddim_schedule, ddim_step
from sculptjax.diffusion.pnp import BlendIn, controlled_eps_fn, injection_gates, make_pnp_cond, pnp_sample
from sculptjax.diffusion.sampling import ddim_sample
from sculptjax.errors import InputError
from sculptjax.models.injection import InjectionPlan
from tests.models.fast_compile import jit as cheap_jit
import pnp_standin as S

pytestmark = pytest.mark.heavy  # collected first (tests/conftest.py)

N = 10


@pytest.fixture
def setup(key):
    p = S.init(key)
    sched = ddim_schedule(S.SDXL_SCHEDULE, N)
    ks = jax.random.split(jax.random.PRNGKey(3), 6)
    c_src, c_un, c_tgt = S.text(ks[0]), S.text(ks[1]), S.text(ks[2])
    x_T = jax.random.normal(ks[3], (4, 4, S.C))
    img = jax.random.uniform(ks[4], (1, 4, 4, 3))
    return p, sched, c_src, c_un, c_tgt, x_T, img


def _source_trajectory(eps_fn, sched, x_T, c):
    """A DDIM sample trajectory with cond c, as an ascending 'inverted' stack (N, h, w, C)."""
    traj = [x_T]
    z = x_T
    for i in range(N - 1):
        z = ddim_step(sched, i, z, eps_fn(z[None], sched.timesteps[i], c)[0]).prev_sample
        traj.append(z)
    return jnp.stack(traj[::-1])


def test_gates_follow_t_greater_than_tau_T():
    f, a = injection_gates(jnp.array([991, 501, 500, 201, 200, 1]), 0.2, 0.5, 1000)
    np.testing.assert_array_equal(np.asarray(f), [True, True, True, True, False, False])
    np.testing.assert_array_equal(np.asarray(a), [True, True, False, False, False, False])


def test_inject_every_step_copies_source(setup):
    p, sched, c_src, c_un, c_tgt, x_T, img = setup
    eps_fn = controlled_eps_fn(S.make_unet_fn(p), S.make_control_fn(p), img, 0.5)
    src = _source_trajectory(eps_fn, sched, x_T, c_src)
    # The same prompt in every stream, and a *different* target prompt: with every
    # site injected at every step the target output depends on the source stream only.
    for conds in [(c_src, c_src, c_src), (c_src, c_un, c_tgt)]:
        cond = make_pnp_cond(*conds)
        res = pnp_sample(eps_fn, sched, src, cond, plan=S.PLAN, tau_f=0.0, tau_A=0.0, guidance_scale=5.0,
                         return_trajectory=True)
        # the source stream inside the PnP batch vs its own DDIM run: other batch positions and
        # programs, so float32 agreement (a few ulps per step), not bit equality
        np.testing.assert_allclose(np.asarray(res.trajectory[:-1]), np.asarray(src[::-1][1:]), rtol=1e-5, atol=1e-5)
    # ...and the guided target with a different prompt does NOT copy without injection
    res0 = pnp_sample(eps_fn, sched, src, cond, plan=S.PLAN, tau_f=1.0, tau_A=1.0, return_trajectory=True)
    assert np.abs(np.asarray(res0.trajectory[:-1]) - np.asarray(src[::-1][1:])).max() > 1e-2


def test_no_injection_equals_plain_cfg_ddim(setup):
    p, sched, c_src, c_un, c_tgt, x_T, img = setup
    eps_fn = controlled_eps_fn(S.make_unet_fn(p), S.make_control_fn(p), img, 0.5)
    src = jax.random.normal(jax.random.PRNGKey(9), (N, 4, 4, S.C))
    cond = make_pnp_cond(c_src, c_un, c_tgt)
    res = pnp_sample(eps_fn, sched, src, cond, plan=S.PLAN, tau_f=1.0, tau_A=1.0, guidance_scale=3.0,
                     x_T=x_T, return_trajectory=True)
    ref = ddim_sample(lambda x, t, c: eps_fn(x, t, c), sched, x_T[None], c_tgt, c_un, guidance_scale=3.0,
                      return_trajectory=True)
    # two samplers' programs over unit-scale latents: float32 agreement, a few ulps per step
    np.testing.assert_allclose(np.asarray(res.trajectory), np.asarray(ref.trajectory[:, 0]), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("which", ["f", "A"])
def test_injection_switches_exactly_at_tau(setup, which):
    """tau = t_k / T: steps 0..k-1 (t > tau T) are injected, step k and after are not."""
    p, sched, c_src, c_un, c_tgt, x_T, img = setup
    eps_fn = controlled_eps_fn(S.make_unet_fn(p), None, None, 0.0)
    src = jax.random.normal(jax.random.PRNGKey(5), (N, 4, 4, S.C))
    cond = make_pnp_cond(c_src, c_un, c_tgt)
    ts = np.asarray(sched.timesteps)
    k = 4
    tau = float(ts[k]) / 1000.0

    @jax.jit
    def ref_step(z, i, on):
        from sculptjax.models.injection import Injection
        off = jnp.asarray(False)
        inj = Injection(S.PLAN, on if which == "f" else off, on if which == "A" else off)
        eps = eps_fn(jnp.stack([src[N - 1 - i], z, z]), sched.timesteps[i], cond, inj)
        return ddim_step(sched, i, z, eps[1] + 5.0 * (eps[2] - eps[1])).prev_sample

    def reference(n_inj):
        # A Python loop choosing the gates per step by index: the first n_inj steps injected.
        z = src[-1]
        for i in range(N):
            on = jnp.asarray(i < n_inj)
            z = ref_step(z, i, on)
        return z

    for tau_v, n_inj in [(tau, k), (tau - 1e-4, k + 1), (tau + 1e-4, k)]:
        kw = dict(tau_f=tau_v, tau_A=1.0) if which == "f" else dict(tau_f=1.0, tau_A=tau_v)
        out = pnp_sample(eps_fn, sched, src, cond, plan=S.PLAN, guidance_scale=5.0, **kw).latent
        np.testing.assert_allclose(np.asarray(out), np.asarray(reference(n_inj)), rtol=1e-5, atol=1e-4)
        assert np.abs(np.asarray(out) - np.asarray(reference(n_inj - 1))).max() > 1e-2


def test_tau_sweep_compiles_once_and_grid_vmaps(setup):
    p, sched, c_src, c_un, c_tgt, x_T, img = setup
    calls = []
    eps_fn = controlled_eps_fn(S.make_unet_fn(p, calls), S.make_control_fn(p), img, 0.5)
    src = jax.random.normal(jax.random.PRNGKey(5), (N, 4, 4, S.C))
    cond = make_pnp_cond(c_src, c_un, c_tgt)
    run = jax.jit(lambda tf, ta: pnp_sample(eps_fn, sched, src, cond, plan=S.PLAN, tau_f=tf, tau_A=ta).latent)
    outs = [run(jnp.float32(tf), jnp.float32(0.5)) for tf in (0.0, 0.3, 0.6, 1.0)]
    assert run._cache_size() == 1
    assert len(calls) == 1 and calls[0] == (3, 4, 4, S.C)  # traced once: ONE batched call per step
    assert len({np.asarray(o).tobytes() for o in outs}) == 4  # the taus do change the result
    grid_f, grid_a = jnp.meshgrid(jnp.array([0.0, 0.6]), jnp.array([0.3, 1.0]))
    grid = jax.vmap(run)(grid_f.ravel(), grid_a.ravel())
    for j, (tf, ta) in enumerate(zip(np.asarray(grid_f.ravel()), np.asarray(grid_a.ravel()))):
        np.testing.assert_allclose(np.asarray(grid[j]), np.asarray(run(jnp.float32(tf), jnp.float32(ta))),
                                   rtol=1e-5, atol=1e-6)


def test_blend_in_final_latent_is_background_outside_mask(setup):
    p, sched, c_src, c_un, c_tgt, x_T, img = setup
    eps_fn = controlled_eps_fn(S.make_unet_fn(p), S.make_control_fn(p), img, 0.5)
    src = jax.random.normal(jax.random.PRNGKey(5), (N, 4, 4, S.C))
    bg = jax.random.normal(jax.random.PRNGKey(6), (4, 4, S.C))
    mask = jnp.zeros((4, 4)).at[1:3, 1:3].set(1.0)
    cond = make_pnp_cond(c_src, c_un, c_tgt)
    key = jax.random.PRNGKey(11)
    res = pnp_sample(eps_fn, sched, src, cond, plan=S.PLAN, blend=BlendIn(mask, bg, key), return_trajectory=True)
    out = np.asarray(res.latent)
    m = np.asarray(mask, bool)
    np.testing.assert_array_equal(out[~m], np.asarray(bg)[~m])
    # intermediate steps: the background's noised path, with the per-step key fold_in(key, i)
    i = 3
    a = sched.alphas_cumprod[sched.timesteps[i] - sched.step_ratio]
    n = jax.random.normal(jax.random.fold_in(key, i), bg.shape)
    want = np.sqrt(a) * np.asarray(bg) + np.sqrt(1 - a) * np.asarray(n)
    np.testing.assert_allclose(np.asarray(res.trajectory[i])[~m], want[~m], rtol=1e-6, atol=1e-6)
    free = pnp_sample(eps_fn, sched, src, cond, plan=S.PLAN).latent
    assert np.abs(np.asarray(free)[m] - out[m]).max() > 0  # the object region is the sampler's


def test_pnp_input_errors(setup):
    p, sched, c_src, c_un, c_tgt, x_T, img = setup
    eps_fn = controlled_eps_fn(S.make_unet_fn(p), None, None, 0.0)
    cond = make_pnp_cond(c_src, c_un, c_tgt)
    with pytest.raises(InputError, match="source_latents"):
        pnp_sample(eps_fn, sched, jnp.zeros((N - 1, 4, 4, 4)), cond, plan=S.PLAN)
    with pytest.raises(InputError, match="layout"):
        pnp_sample(eps_fn, sched, jnp.zeros((N, 4, 4, 4)), cond, plan=InjectionPlan((S.RES,), (), n_streams=2,
                                                                                    targets=(1,)))
    with pytest.raises(InputError, match="leading axis 3"):
        pnp_sample(eps_fn, sched, jnp.zeros((N, 4, 4, 4)), c_tgt, plan=S.PLAN)


# --------------------------------------------------------------------------------------------------
# Parity with a reference written on diffusers: forward hooks on resnet.conv2 and an attention
# processor on attn1 that copy the source third of the batch into the two target thirds.
# --------------------------------------------------------------------------------------------------

def _torch_pnp_reference(m, src, cond, ts_sched, tau_f, tau_A, g, res_sites, att_sites, control=None):
    import torch
    import torch.nn.functional as F

    state = {"feat": False, "attn": False}

    def copy_source(x):
        b = x.shape[0] // 3
        x = x.clone()
        x[b:] = torch.cat([x[:b]] * 2)
        return x

    class InjectAttn:
        def __call__(self, attn, hidden_states, encoder_hidden_states=None, attention_mask=None, temb=None, **kw):
            B = hidden_states.shape[0]
            q, k, v = attn.to_q(hidden_states), attn.to_k(hidden_states), attn.to_v(hidden_states)
            if state["attn"]:
                q, k = copy_source(q), copy_source(k)
            h = attn.heads
            sh = lambda a: a.view(B, -1, h, a.shape[-1] // h).transpose(1, 2)  # noqa: E731
            o = F.scaled_dot_product_attention(sh(q), sh(k), sh(v)).transpose(1, 2).reshape(B, -1, q.shape[-1])
            return attn.to_out[1](attn.to_out[0](o))

    hooks = []
    procs = {}
    original = dict(m.attn_processors)
    for name, proc in original.items():
        site = name[: -len(".processor")]
        procs[name] = InjectAttn() if site in att_sites else proc
    m.set_attn_processor(procs)
    for name in res_sites:
        mod = m.get_submodule(name).conv2
        hooks.append(mod.register_forward_hook(lambda mod, inp, out: copy_source(out) if state["feat"] else out))
    try:
        N = len(ts_sched.timesteps)
        z = torch.from_numpy(src[-1].transpose(2, 0, 1)[None].copy())
        with torch.no_grad():
            for i, t in enumerate(ts_sched.timesteps):
                state["feat"], state["attn"] = bool(t > tau_f * 1000), bool(t > tau_A * 1000)
                s = torch.from_numpy(src[N - 1 - i].transpose(2, 0, 1)[None].copy())
                x = torch.cat([s, z, z])
                kw = {}
                if control is not None:
                    cn, img, scale = control
                    down, mid = cn(x, t, torch.from_numpy(cond["text"]), controlnet_cond=img.repeat(3, 1, 1, 1),
                                   conditioning_scale=scale,
                                   added_cond_kwargs={"text_embeds": torch.from_numpy(cond["text_embeds"]),
                                                      "time_ids": torch.from_numpy(cond["time_ids"])},
                                   return_dict=False)
                    kw = dict(down_block_additional_residuals=down, mid_block_additional_residual=mid)
                from tiny_sdxl import torch_unet_call
                eps = torch_unet_call(m, x.numpy(), t, cond, **kw)
                e = eps[1:2] + g * (eps[2:3] - eps[1:2])
                z = ts_sched.step(e, t, z).prev_sample
    finally:
        for hk in hooks:
            hk.remove()
        m.set_attn_processor(original)
    return z[0].numpy().transpose(1, 2, 0)


def test_pnp_matches_diffusers_hook_reference(rng):
    from diffusers import DDIMScheduler

    import tiny_sdxl as TS
    from sculptjax.diffusion.schedules import ScheduleConfig
    from sculptjax.models.injection import pnp_plan

    m, _, (module, params) = TS.tiny_unet()
    n = 10
    tsched = DDIMScheduler(**TS.SCHEDULER_CONFIG)
    tsched.set_timesteps(n)
    sched = ddim_schedule(ScheduleConfig(**TS.SCHEDULER_CONFIG), n)
    src = rng.standard_normal((n, 8, 8, 4)).astype(np.float32)
    cond = TS.random_cond(rng, 3)
    sites = module.site_names()
    res_sites = tuple(s for s in sites["resnets"] if s.startswith("up_blocks.0."))  # the official set
    att_sites = sites["attentions"]  # all decoder self-attention
    plan = pnp_plan(res_sites, att_sites)

    def sample(p, s, c, tf, ta, g):  # the UNet parameters are an argument, not constants folded into the program
        eps_fn = controlled_eps_fn(TS.make_unet_fn(module, p), None, None, 0.0)
        return pnp_sample(eps_fn, sched, s, c, plan=plan, tau_f=tf, tau_A=ta, guidance_scale=g).latent

    run = cheap_jit(sample)  # a parity check: XLA:CPU's cheap pipeline (tests/models/fast_compile.py)
    for tau_f, tau_A in [(0.2, 0.5), (0.0, 0.0)]:
        ours = np.asarray(run(params, jnp.asarray(src), TS.to_jax_cond(cond), tau_f, tau_A, 5.0))
        ref = _torch_pnp_reference(m, src, cond, tsched, tau_f, tau_A, 5.0, res_sites, att_sites)
        rel = np.abs(ours - ref).max() / np.abs(ref).max()
        assert rel < 1e-4, (tau_f, tau_A, rel)
    # the reference really injects: without injection it ends elsewhere
    free = _torch_pnp_reference(m, src, cond, tsched, 1.0, 1.0, 5.0, res_sites, att_sites)
    assert np.abs(free - ref).max() / np.abs(ref).max() > 1e-2
    assert run._cache_size() == 1


def test_pnp_with_depth_controlnet_matches_diffusers(rng):
    """The same parity with a tiny depth ControlNet on all three streams (scale traced)."""
    import torch
    from diffusers import DDIMScheduler

    import tiny_sdxl as TS
    from sculptjax.diffusion.schedules import ScheduleConfig
    from sculptjax.models.injection import pnp_plan

    m, _, (module, params) = TS.tiny_unet()
    cn, _, (cmod, cparams) = TS.tiny_controlnet()
    n = 6
    tsched = DDIMScheduler(**TS.SCHEDULER_CONFIG)
    tsched.set_timesteps(n)
    sched = ddim_schedule(ScheduleConfig(**TS.SCHEDULER_CONFIG), n)
    src = rng.standard_normal((n, 8, 8, 4)).astype(np.float32)
    cond = TS.random_cond(rng, 3)
    depth = rng.random((1, 64, 64, 3)).astype(np.float32)
    sites = module.site_names()
    res_sites = tuple(s for s in sites["resnets"] if s.startswith("up_blocks.0."))
    plan = pnp_plan(res_sites, sites["attentions"])
    def sample(p, cp, d, s, c):  # one program under the parity checks' cheap XLA pipeline
        eps_fn = controlled_eps_fn(TS.make_unet_fn(module, p), TS.make_control_fn(cmod, cp), d, 0.5)
        return pnp_sample(eps_fn, sched, s, c, plan=plan, tau_f=0.2, tau_A=0.5, guidance_scale=5.0).latent

    ours = np.asarray(cheap_jit(sample)(params, cparams, jnp.asarray(depth), jnp.asarray(src), TS.to_jax_cond(cond)))
    img = torch.from_numpy(depth.transpose(0, 3, 1, 2).copy())
    ref = _torch_pnp_reference(m, src, cond, tsched, 0.2, 0.5, 5.0, res_sites, sites["attentions"],
                               control=(cn, img, 0.5))
    rel = np.abs(ours - ref).max() / np.abs(ref).max()
    assert rel < 1e-4, rel
    no_ctl = _torch_pnp_reference(m, src, cond, tsched, 0.2, 0.5, 5.0, res_sites, sites["attentions"])
    assert np.abs(no_ctl - ref).max() / np.abs(ref).max() > 1e-3  # the control really acts

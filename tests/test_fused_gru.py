"""FusedGRU (gnc_meta.guidance.fused_gru) against nn.GRU: outputs, final state and every gradient,
state-dict interchange, and the fallback to nn.GRU's own computation."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from gnc_meta.guidance import fused_gru as fg


@pytest.fixture(scope="module")
def fused():
    """Skips when the C++ extension cannot be built here (or GNC_META_FUSED_GRU=0)."""
    if not fg.available():
        pytest.skip(f"fused GRU extension unavailable: {fg._error or fg.ENV_VAR + '=0'}")
    return True


def _pair(i: int, h: int, seed: int = 0, dtype=torch.float32):
    torch.manual_seed(seed)
    ref = nn.GRU(i, h, batch_first=True).to(dtype)
    new = fg.FusedGRU(i, h).to(dtype)
    new.load_state_dict(ref.state_dict())
    return ref, new


def _run(module, x, h0, wy, wh):
    """Forward + backward of a loss using both outputs; returns outputs and all gradients."""
    module.zero_grad(set_to_none=True)
    x = x.detach().requires_grad_(True)
    h0 = None if h0 is None else h0.detach().requires_grad_(True)
    y, h_t = module(x, h0)
    ((y * wy).sum() + (h_t * wh).sum()).backward()
    grads = {"x": x.grad, **{n: p.grad for n, p in module.named_parameters()}}
    if h0 is not None:
        grads["h0"] = h0.grad
    return y, h_t, grads


def _close(a, b, name=""):
    torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5 * float(b.detach().abs().max()) + 1e-12,
                               msg=lambda m: f"{name}: {m}")


CASES = [  # B, T, I, H, with h0
    (3, 1, 5, 4, True),
    (30, 1, 50, 38, False),
    (7, 13, 6, 5, False),
    (30, 20, 50, 38, True),
    (5, 60, 50, 38, True),
    (2, 200, 50, 38, False),
]


@pytest.mark.parametrize("b,t,i,h,with_h0", CASES)
def test_matches_nn_gru(fused, b, t, i, h, with_h0):
    ref, new = _pair(i, h, seed=b * 1000 + t)
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(b, t, i, generator=gen)
    h0 = torch.randn(1, b, h, generator=gen) if with_h0 else None
    wy, wh = torch.randn(b, t, h, generator=gen), torch.randn(1, b, h, generator=gen)
    y_ref, h_ref, g_ref = _run(ref, x, h0, wy, wh)
    y_new, h_new, g_new = _run(new, x, h0, wy, wh)
    assert type(y_new.grad_fn).__name__ == "FusedGRUFunctionBackward"  # the fused path ran
    assert y_new.shape == y_ref.shape and h_new.shape == h_ref.shape
    _close(y_new, y_ref, "y")
    _close(h_new, h_ref, "h_T")
    assert g_new.keys() == g_ref.keys()
    for name in g_ref:
        _close(g_new[name], g_ref[name], name)


def test_partial_requires_grad(fused):
    """Input without grad, frozen weights: only the asked-for gradients, still nn.GRU's."""
    ref, new = _pair(6, 5)
    for m in (ref, new):
        m.weight_ih_l0.requires_grad_(False)
        m.bias_hh_l0.requires_grad_(False)
    x = torch.randn(4, 9, 6)
    outs = []
    for m in (ref, new):
        y, h_t = m(x)
        (y.square().sum() + h_t.sum()).backward()
        outs.append((y, m.weight_hh_l0.grad, m.bias_ih_l0.grad))
        assert m.weight_ih_l0.grad is None and m.bias_hh_l0.grad is None
    assert type(outs[1][0].grad_fn).__name__ == "FusedGRUFunctionBackward"
    for a, b in zip(outs[1], outs[0]):
        _close(a, b)


def test_unbatched_and_only_h_t_used(fused):
    ref, new = _pair(4, 3)
    x = torch.randn(11, 4)
    h0 = torch.randn(1, 3)
    res = []
    for m in (ref, new):
        xx = x.clone().requires_grad_(True)
        y, h_t = m(xx, h0)
        assert y.shape == (11, 3) and h_t.shape == (1, 3)
        h_t.sum().backward()  # y unused: its gradient arrives as None / zeros
        res.append((y, h_t, xx.grad, m.weight_hh_l0.grad))
    for a, b in zip(res[1], res[0]):
        _close(a, b)


def test_no_grad_is_nn_gru_exactly(fused):
    ref, new = _pair(50, 38)
    x, h0 = torch.randn(40, 1, 50), torch.randn(1, 40, 38)
    with torch.no_grad():
        for args in ((x, h0), (x,), (torch.randn(3, 25, 50),)):
            y_ref, h_ref = ref(*args)
            y_new, h_new = new(*args)
            assert torch.equal(y_new, y_ref) and torch.equal(h_new, h_ref)


def test_state_dicts_interchangeable():
    torch.manual_seed(3)
    ref = nn.GRU(50, 38, batch_first=True)
    torch.manual_seed(3)
    new = fg.FusedGRU(50, 38)
    assert [(n, p.shape) for n, p in ref.named_parameters()] == \
           [(n, p.shape) for n, p in new.named_parameters()]
    for a, b in zip(ref.parameters(), new.parameters()):  # same initialisation too
        assert torch.equal(a, b)
    other = nn.GRU(50, 38, batch_first=True)
    new.load_state_dict(other.state_dict())  # strict
    ref.load_state_dict(new.state_dict())
    for a, b in zip(ref.state_dict().values(), other.state_dict().values()):
        assert torch.equal(a, b)


def test_in_policy_trunk(fused):
    """Swapped into a recurrent PolicyNet trunk: same outputs and gradients."""
    from gnc_meta.guidance.networks import PolicyNet
    torch.manual_seed(0)
    net = PolicyNet(5, 3, recurrent=True)
    gru = net.trunk.l2
    fast = fg.FusedGRU(gru.input_size, gru.hidden_size)
    fast.load_state_dict(gru.state_dict())
    x = torch.randn(16, 20, 5)
    h = torch.randn(1, 16, gru.hidden_size)
    res = []
    for layer in (gru, fast):
        net.trunk.l2 = layer
        net.zero_grad(set_to_none=True)
        mean, h_t = net(x, h)
        mean.square().sum().backward()
        res.append([mean, h_t] + [p.grad for p in net.parameters() if p.grad is not None])
    assert len(res[0]) == len(res[1])
    for a, b in zip(res[1], res[0]):
        _close(a, b)


def _check_exact_fallback(new, ref):
    x = torch.randn(6, 15, 7, requires_grad=True)
    h0 = torch.randn(1, 6, 5)
    y_new, h_new = new(x, h0)
    assert type(y_new.grad_fn).__name__ != "FusedGRUFunctionBackward"
    y_ref, h_ref = ref(x, h0)
    assert torch.equal(y_new, y_ref) and torch.equal(h_new, h_ref)
    g_new = torch.autograd.grad(y_new.sum() + h_new.sum(), [x, *new.parameters()])
    g_ref = torch.autograd.grad(y_ref.sum() + h_ref.sum(), [x, *ref.parameters()])
    for a, b in zip(g_new, g_ref):
        assert torch.equal(a, b)


def test_fallback_env_var(monkeypatch):
    monkeypatch.setenv(fg.ENV_VAR, "0")
    assert not fg.available()
    ref, new = _pair(7, 5)
    _check_exact_fallback(new, ref)


def test_fallback_when_build_fails(monkeypatch):
    def broken():
        raise RuntimeError("Error building extension 'x': no compiler")
    monkeypatch.delenv(fg.ENV_VAR, raising=False)
    monkeypatch.setattr(fg, "_build", broken)
    monkeypatch.setattr(fg, "_tried", False)
    monkeypatch.setattr(fg, "_ops", None)
    monkeypatch.setattr(fg, "_error", None)
    with pytest.warns(RuntimeWarning, match="using nn.GRU's computation"):
        assert not fg.available()
    assert not fg.available()  # warned once; the result is remembered
    ref, new = _pair(7, 5)
    _check_exact_fallback(new, ref)


def test_gradcheck_float64(fused):
    gen = torch.Generator().manual_seed(0)
    b, t, i, h = 2, 4, 3, 2
    args = [torch.randn(*s, generator=gen, dtype=torch.float64, requires_grad=True)
            for s in ((b, t, i), (b, h), (3 * h, i), (3 * h, h), (3 * h,), (3 * h,))]
    assert torch.autograd.gradcheck(fg.FusedGRUFunction.apply, args, eps=1e-6, atol=1e-6)


def test_float64_matches_nn_gru(fused):
    ref, new = _pair(6, 4, dtype=torch.float64)
    gen = torch.Generator().manual_seed(2)
    x = torch.randn(3, 10, 6, generator=gen, dtype=torch.float64)
    h0 = torch.randn(1, 3, 4, generator=gen, dtype=torch.float64)
    wy = torch.randn(3, 10, 4, generator=gen, dtype=torch.float64)
    wh = torch.randn(1, 3, 4, generator=gen, dtype=torch.float64)
    y_ref, h_ref, g_ref = _run(ref, x, h0, wy, wh)
    y_new, h_new, g_new = _run(new, x, h0, wy, wh)
    torch.testing.assert_close(y_new, y_ref, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(h_new, h_ref, rtol=1e-12, atol=1e-12)
    for name in g_ref:
        torch.testing.assert_close(g_new[name], g_ref[name], rtol=1e-10, atol=1e-10)

"""`modules/tensor_net.py`: TorchRL modules evaluated on plain tensors, against the modules
themselves on a TensorDict, bit for bit."""
from __future__ import annotations

import pytest
import torch
from _messages import exact
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Bounded
from torchrl.modules import MLP, SafeModule, TanhModule

from uav_torchrl.modules.tensor_net import _TensorNet, _Unsupported


def _same_as_module(module, out_key, **inputs):
    td = module(TensorDict(dict(inputs), batch_size=[next(iter(inputs.values())).shape[0]]))
    got = _TensorNet(module, None, out_key)(**inputs)
    torch.testing.assert_close(got, td.get(out_key), rtol=0, atol=0)
    return got


@pytest.mark.parametrize("clamp", [False, True])
@pytest.mark.parametrize("low, high", [(-1.0, 1.0), (-2.0, 3.0)])
def test_a_tanh_squash_is_the_modules_own(clamp, low, high):
    """Saturated inputs (+-50) show the clamp at 1 - eps; the affine map only off [-1, 1]."""
    net = TensorDictSequential(
        TensorDictModule(lambda x: x, ["x"], ["u"]),
        TanhModule(["u"], ["y"], low=torch.full((3,), low), high=torch.full((3,), high), clamp=clamp))
    x = torch.tensor([[-50.0, 0.3, 50.0], [0.0, -0.7, 1e-3]])
    y = _same_as_module(net, "y", x=x)
    if clamp and (low, high) == (-1.0, 1.0):
        eps = torch.finfo(torch.float32).resolution
        assert float(y.max()) == pytest.approx(1 - eps) and float(y.min()) == pytest.approx(-1 + eps)


def test_a_nested_tanh_output_key_finds_its_bounds():
    net = TensorDictSequential(
        TensorDictModule(lambda x: x, ["x"], ["u"]),
        TanhModule(["u"], [("agent", "y")], low=torch.full((2,), -2.0), high=torch.full((2,), 2.0)))
    _same_as_module(net, ("agent", "y"), x=torch.tensor([[0.5, -3.0]]))


def test_modules_with_their_own_forward_or_checks_are_refused_by_name():
    safe = SafeModule(MLP(in_features=2, out_features=2, num_cells=[4]), ["x"], ["y"],
                      spec=Bounded(-1.0, 1.0, (2,)), safe=True)  # it projects onto its spec
    with pytest.raises(_Unsupported, match=exact('cannot evaluate SafeModule on plain tensors')):
        _TensorNet(safe, None, "y")

    class Custom(TensorDictModule):
        def forward(self, td, *args, **kwargs):
            return super().forward(td, *args, **kwargs)

    with pytest.raises(_Unsupported, match=exact("cannot evaluate Custom on plain tensors")):
        _TensorNet(Custom(lambda x: x, ["x"], ["y"]), None, "y")
    unsafe = SafeModule(MLP(in_features=2, out_features=2, num_cells=[4]), ["x"], ["y"], safe=False)
    _same_as_module(unsafe, "y", x=torch.randn(3, 2))

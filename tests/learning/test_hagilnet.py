import torch

from hagil_service.learning.nn import HagilNet, NetConfig


def test_head_grows_and_keeps_old_weights():
    net = HagilNet(10, 2)
    w, b = net.head.weight.detach().clone(), net.head.bias.detach().clone()
    net.add_classes(3)
    assert net.num_classes == 5
    assert torch.equal(net.head.weight[:2], w) and torch.equal(net.head.bias[:2], b)


def test_batch_of_one_trains_and_predicts():
    torch.manual_seed(0)
    net = HagilNet(10, 3)
    net.train()
    opt = torch.optim.Adam(net.parameters())
    loss = torch.nn.functional.cross_entropy(net(torch.randn(1, 10)), torch.tensor([1]))
    loss.backward()
    opt.step()
    assert torch.isfinite(loss)
    net.eval()
    with torch.no_grad():
        assert net(torch.randn(1, 10)).shape == (1, 3)


def test_folded_eval_path_equals_the_module_path():
    torch.manual_seed(0)
    net = HagilNet(30, 4, NetConfig(hidden=(16, 8)))
    net.train()
    for _ in range(3):  # move the BN running statistics away from their initial values
        net(torch.randn(32, 30) * 3 + 1)
    net.eval()
    x = torch.randn(5, 30)
    with torch.no_grad():
        fast = net.features(x)
    reference = net.body(x)  # grad enabled: the plain module path
    torch.testing.assert_close(fast, reference.detach(), atol=1e-5, rtol=1e-5)
    # Training again must invalidate the folded copy.
    net.train()
    net(torch.randn(32, 30) * 5)
    net.eval()
    with torch.no_grad():
        torch.testing.assert_close(net.features(x), net.body(x), atol=1e-5, rtol=1e-5)


def test_configurable_depth_width_and_no_regularisation():
    net = HagilNet(12, 2, NetConfig(hidden=(32, 16, 8), dropout=0.0, batch_norm=False))
    linears = [m for m in net.body if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [32, 16, 8]
    assert not any(isinstance(m, (torch.nn.BatchNorm1d, torch.nn.Dropout)) for m in net.body)

"""KINet's parts: where each loss's gradients go, the KL, the deterministic variant, equivariance, learning."""

from __future__ import annotations

import pytest
import torch

from kinet_manip.config import ModelConfig
from kinet_manip.model.interaction import gaussian_kl
from kinet_manip.model.kinet import KINet
from kinet_manip.model.keypoints import cell_centres, competing, gaussian_maps

B, K, S = 4, 5, 32


def small(model: str = "kinet", **kw) -> KINet:
    torch.manual_seed(0)
    return KINet(ModelConfig(model=model, keypoints=K, image_size=S, channels=(8, 8, 16), node_dim=16, hidden=32, **kw))


def batch(seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    I0, It, It1 = torch.rand(3, B, 3, S, S, generator=g)
    return I0, It, It1, torch.rand(B, 4, generator=g) * 2 - 1


def grads_of(model: KINet, loss: torch.Tensor) -> dict[str, bool]:
    model.zero_grad(set_to_none=True)
    loss.backward(retain_graph=True)
    return {name: any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())
            for name, part in model.named_children()}


def test_only_the_image_losses_reach_the_detector_and_the_decoder():
    model = small()
    model.train()
    out = model(*batch())
    rec = grads_of(model, out.losses["rec"])
    assert rec == {"detector": True, "reconstructor": True, "node_encoder": False, "dynamics": False}
    for name in ("fwd", "ctr", "infer"):
        reached = grads_of(model, out.losses[name])
        assert not reached["detector"] and not reached["reconstructor"], name
        assert reached["dynamics"], name
    assert grads_of(model, out.losses["ctr"])["node_encoder"]


def test_kl_is_zero_when_the_posterior_is_the_prior():
    assert float(gaussian_kl(torch.zeros(3), torch.zeros(3)).abs().max()) == 0.0
    assert float(gaussian_kl(torch.tensor([0.5]), torch.tensor([0.0]))) == pytest.approx(0.125)
    assert float(gaussian_kl(torch.tensor([0.0]), torch.tensor([0.3]))) > 0


def test_the_deterministic_variant_weighs_every_edge_one_and_has_no_kl():
    model = small("kinet-deterministic")
    out = model(*batch())
    z = out.prediction.edge_prob
    off = ~torch.eye(K, dtype=torch.bool)
    assert torch.all(z[:, off] == 1.0) and torch.all(z[:, ~off] == 0.0)
    assert float(out.losses["infer"]) == 0.0 and model.dynamics.posterior is None
    probabilistic = small("kinet")(*batch()).prediction.edge_prob
    assert torch.all((probabilistic[:, off] > 0) & (probabilistic[:, off] < 1))


def test_the_no_ctr_variant_has_no_contrastive_loss():
    assert float(small("kinet-no-ctr")(*batch()).losses["ctr"].detach()) == 0.0
    assert float(small("kinet")(*batch()).losses["ctr"].detach()) > 0.0


def test_permuting_keypoints_permutes_the_predictions():
    model = small()
    model.eval()
    I0, It, _, u = batch()
    graph = model.encode(It)
    perm = torch.randperm(K, generator=torch.Generator().manual_seed(3))
    permuted = type(graph)(graph.xy[:, perm], graph.visual[:, perm], graph.nodes[:, perm], graph.edges[:, perm][:, :, perm])
    a, b = model.predict(graph, u), model.predict(permuted, u)
    torch.testing.assert_close(b.xy_next, a.xy_next[:, perm], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(b.nodes_next, a.nodes_next[:, perm], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(b.edge_prob, a.edge_prob[:, perm][:, :, perm], rtol=1e-5, atol=1e-6)


def test_one_graph_many_pushes_in_one_batch_and_rendering():
    model = small()
    model.eval()
    I0, It, _, _ = batch()
    graph = model.encode(It[:1])
    pushes = torch.rand(7, 4) * 2 - 1
    many = model.predict(graph, pushes)
    assert many.xy_next.shape == (7, K, 2)
    one = model.predict(graph, pushes[3:4])
    torch.testing.assert_close(many.xy_next[3:4], one.xy_next)
    frames = model.render(I0[:1], many.xy_next)
    assert frames.shape == (7, 3, S, S)
    with pytest.raises(ValueError):
        model.predict(model.encode(It[:2]), pushes)


def test_keypoints_sit_where_the_heatmap_peaks():
    """The spatial-softmax grid is the pixel-centre grid of kinet_manip.data.coords."""
    centres = cell_centres(8, 32)
    assert float(centres[0]) == pytest.approx(2 * 1.5 / 31 - 1) and float(centres[-1]) == pytest.approx(-float(centres[0]))
    xy = torch.tensor([[[0.25, -0.5]]])
    maps = gaussian_maps(xy, 32, 32, 0.05, 32)
    row, col = divmod(int(maps.flatten().argmax()), 32)
    assert abs(2 * col / 31 - 1 - 0.25) < 2 / 31 and abs(2 * row / 31 - 1 + 0.5) < 2 / 31


def test_competing_heatmaps_send_a_second_keypoint_to_another_object():
    """Two keypoints both respond most to cell A (keypoint 0 more strongly); keypoint 1 also responds to B.
    Alone, keypoint 1 peaks at A; competing for cells, it moves to B while keypoint 0 keeps A."""
    logits = torch.zeros(1, 2, 4, 4)
    logits[0, 0, 1, 1] = 8.0  # A
    logits[0, 1, 1, 1] = 6.0
    logits[0, 1, 2, 3] = 5.0  # B
    plain = torch.softmax(logits.flatten(2), -1)
    fought = torch.softmax(competing(logits).flatten(2), -1)
    a, b = 1 * 4 + 1, 2 * 4 + 3
    assert int(plain[0, 1].argmax()) == a and int(plain[0, 0].argmax()) == a
    assert int(fought[0, 1].argmax()) == b and int(fought[0, 0].argmax()) == a
    # The strength scales the share: 0 is no competition, a weak one leaves keypoint 1 at A.
    assert torch.equal(competing(logits, 0.0), logits)
    assert int(torch.softmax(competing(logits, 0.25).flatten(2), -1)[0, 1].argmax()) == a
    model = small(competition=True)
    out = model(*batch())
    assert torch.isfinite(out.losses["total"]) and torch.allclose(out.kp0.heatmaps.sum((-2, -1)), torch.ones(B, K))


def test_it_learns_the_keypoint_forward_model_on_a_handful_of_transitions():
    """Frozen detector on fixed frames: the forward error of the graph falls more than tenfold."""
    model = small()
    I0, It, It1, u = batch(5)
    for p in (*model.detector.parameters(), *model.reconstructor.parameters()):
        p.requires_grad_(False)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    torch.manual_seed(0)
    errors = []
    for _ in range(300):
        out = model(I0, It, It1, u)
        opt.zero_grad()
        out.losses["fwd"].backward()
        opt.step()
        errors.append(float(out.losses["fwd"].detach()))
    assert errors[-1] < errors[0] / 10, (errors[0], errors[-1])


def test_fine_heatmaps_are_twice_as_fine_and_pool_onto_the_feature_grid():
    model = small(fine_heatmaps=True)
    out = model(*batch())
    h = out.kp0.features.shape[-1]
    assert out.kp0.heatmaps.shape[-1] == 2 * h and torch.isfinite(out.losses["total"])
    # A heatmap all on one fine cell pools exactly the feature cell that holds it.
    kp = out.kp0
    one = torch.zeros_like(kp.heatmaps)
    one[:, :, 5, 7] = 1.0
    pooled = type(kp)(kp.xy, one, kp.features, kp.skips).pooled()
    assert torch.allclose(pooled, kp.features[:, :, 2, 3][:, None].expand_as(pooled))

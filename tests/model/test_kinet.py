"""KINet's parts: where each loss's gradients go, the bottleneck, the KL, the deterministic variant, equivariance,
learning, frames shared by consecutive pushes, mixed precision."""

from __future__ import annotations

import pytest
import torch

from kinet_manip.errors import ConfigError
from kinet_manip.model import kinet, losses
from kinet_manip.model.config import KINetConfig
from kinet_manip.model.graph import mlp, pairwise, pairwise_sum
from kinet_manip.model.interaction import gaussian_kl
from kinet_manip.model.keypoints import cell_centres, conv_block, gaussian_maps, moments
from kinet_manip.model.kinet import KINet
from kinet_manip.model.reconstruction import Decoder, carry, transport

B, K, S = 4, 5, 32


def small(model: str = "kinet", **kw) -> KINet:
    torch.manual_seed(0)
    return KINet(
        KINetConfig(
            model=model, keypoints=K, image_size=S, feature_channels=8, map_size=8, node_dim=16, hidden=32, **kw
        )
    )


def batch(seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    It, It1 = torch.rand(2, B, 3, S, S, generator=g)
    return It, It1, torch.rand(B, 4, generator=g) * 2 - 1


def grads_of(model: KINet, loss: torch.Tensor) -> dict[str, bool]:
    model.zero_grad(set_to_none=True)
    loss.backward(retain_graph=True)
    return {
        name: any(p.grad is not None and p.grad.abs().sum() > 0 for p in part.parameters())
        for name, part in model.named_children()
    }


def test_only_the_image_losses_reach_the_detector_and_the_decoder():
    model = small(w_cover=0.1)
    model.train()
    out = model(*batch(), torch.tensor([0, 0, 0, 1, 1, 1, 2, 2])[:B], torch.tensor([0, 1, 2, 0, 1, 2, 0, 1])[:B])
    assert float(out.losses["rollout"].detach()) > 0
    rec = grads_of(model, out.losses["rec"])
    assert rec == {"detector": True, "reconstructor": True, "node_encoder": False, "dynamics": False}
    for name in ("spread", "cover"):
        assert grads_of(model, out.losses[name]) == {
            "detector": True,
            "reconstructor": False,
            "node_encoder": False,
            "dynamics": False,
        }
    for name in ("fwd", "rollout", "ctr", "infer"):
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


def test_the_vcdn_variant_plans_from_positions_alone_with_the_push_in_every_node():
    model = small("vcdn")
    out = model(*runs_batch()[:3], *runs_batch()[3:])
    assert float(out.losses["ctr"].detach()) == 0.0 and float(out.losses["rec"].detach()) > 0.0
    model.eval()
    It, _, u = batch()
    graph = model.encode(It)
    other = model.node_encoder(graph.xy, torch.randn_like(graph.visual))  # other visual features, same positions
    torch.testing.assert_close(model.predict(other, u).xy_next, model.predict(graph, u).xy_next)
    assert not torch.allclose(model.predict(graph, u.flip(0)).xy_next, model.predict(graph, u).xy_next)
    one, pushes = model.encode(It[:1]), torch.rand(5, 4) * 2 - 1
    torch.testing.assert_close(model.predict(one, pushes).xy_next, model.predict(one.repeat(5), pushes).xy_next)
    kinet = small()
    assert not torch.allclose(
        kinet.predict(kinet.node_encoder(graph.xy, torch.randn_like(graph.visual)), u).xy_next,
        kinet.predict(kinet.node_encoder(graph.xy, graph.visual), u).xy_next,
    )


@pytest.mark.parametrize("variant, options", [("kinet", {}), ("vcdn", {}), ("kinet", {"push_messages": True})])
def test_permuting_keypoints_permutes_the_predictions(variant, options):
    model = small(variant, **options)
    model.eval()
    It, _, u = batch()
    graph = model.encode(It)
    perm = torch.randperm(K, generator=torch.Generator().manual_seed(3))
    permuted = type(graph)(
        graph.xy[:, perm], graph.visual[:, perm], graph.nodes[:, perm], graph.edges[:, perm][:, :, perm]
    )
    a, b = model.predict(graph, u), model.predict(permuted, u)
    torch.testing.assert_close(b.xy_next, a.xy_next[:, perm], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(b.nodes_next, a.nodes_next[:, perm], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(b.edge_prob, a.edge_prob[:, perm][:, :, perm], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("options", [{}, {"push_messages": True}])
def test_one_graph_many_pushes_in_one_batch_and_rendering(options):
    model = small(**options)
    model.eval()
    It, _, _ = batch()
    graph = model.encode(It[:1])
    pushes = torch.rand(7, 4) * 2 - 1
    many = model.predict(graph, pushes)
    assert many.xy_next.shape == (7, K, 2)
    one = model.predict(graph, pushes[3:4])
    torch.testing.assert_close(many.xy_next[3:4], one.xy_next)
    repeated = model.predict(graph.repeat(7), pushes)  # each push with its own copy of the graph
    torch.testing.assert_close(many.xy_next, repeated.xy_next)
    torch.testing.assert_close(many.nodes_next, repeated.nodes_next)
    torch.testing.assert_close(many.edge_prob, repeated.edge_prob)
    frames = model.render(It[:1], many.xy_next)
    assert frames.shape == (7, 3, S, S)
    with pytest.raises(ValueError):
        model.predict(model.encode(It[:2]), pushes)


def test_keypoints_sit_where_the_heatmap_peaks():
    """The spatial-softmax grid is the pixel-centre grid of kinet_manip.data.coords."""
    centres = cell_centres(8, 32)
    assert float(centres[0]) == pytest.approx(2 * 1.5 / 31 - 1) and float(centres[-1]) == pytest.approx(
        -float(centres[0])
    )
    xy = torch.tensor([[[0.25, -0.5]]])
    maps = gaussian_maps(xy, 32, 32, 0.05, 32)
    row, col = divmod(int(maps.flatten().argmax()), 32)
    assert abs(2 * col / 31 - 1 - 0.25) < 2 / 31 and abs(2 * row / 31 - 1 + 0.5) < 2 / 31


def test_a_flat_heatmap_pays_the_spread_term_and_a_peaked_one_does_not():
    """Spread is sqrt(var x + var y) under the heatmap: sqrt(2/3 ...) for a flat map over [-1, 1]^2,
    zero for one cell; the term charges only what exceeds sqrt(2) sigma."""
    flat = torch.full((1, 1, 16, 16), 1 / 256)
    centres = cell_centres(16, 64)
    _, spread = moments(flat, 64)
    assert float(spread) == pytest.approx(float((2 * centres.pow(2).mean()).sqrt()), rel=1e-4)
    one = torch.zeros(1, 1, 16, 16)
    one[0, 0, 3, 5] = 1
    xy, peaked = moments(one, 64)
    assert float(peaked) < 1e-3 and torch.allclose(xy, torch.stack([centres[5], centres[3]]).view(1, 1, 2))
    both = torch.cat([spread, peaked], dim=1)
    assert float(losses.spread(both, 0.1)) == pytest.approx(float(spread) - 0.1 * 2**0.5, rel=1e-4)


def test_what_changed_pulls_the_nearest_keypoint_and_nothing_else():
    """A square that moved between two frames: the change map holds its old and new place and sums to 1;
    the cover term's gradient moves only the keypoint nearest to it, towards it, and a keypoint on it
    pays almost nothing. A frame pair where nothing changed costs nothing."""
    before, after = torch.zeros(2, 1, 3, 64, 64)
    before[0, :, 8:16, 8:16] = 1.0
    after[0, :, 8:16, 12:20] = 1.0
    change = losses.change_map(before, after, 16)
    assert float(change.sum()) == pytest.approx(1.0) and change[0, 2:4, 2:5].sum() > 0.99
    assert float(losses.change_map(before, before, 16).sum()) == 0.0
    centre = (2 * torch.tensor([13.5, 11.5]) / 63 - 1).view(1, 1, 2)
    xy = torch.tensor([[[0.0, 0.0], [0.8, 0.8], [-0.9, 0.9]]], requires_grad=True)
    losses.cover(change, xy, 64).backward()
    g = xy.grad[0]
    assert g[1:].abs().max() == 0  # only the nearest keypoint is pulled
    assert float((g[0] * (xy[0, 0] - centre[0, 0]).detach()).sum()) > 0  # gradient descent moves it towards the square
    on = losses.cover(change, centre, 64)
    assert float(on) < 0.1 * float(losses.cover(change, xy.detach(), 64))
    assert float(losses.cover(losses.change_map(before, before, 16), xy.detach(), 64)) == 0.0


def test_transport_swaps_in_the_target_features_under_the_keypoints_only():
    source, target = torch.zeros(1, 2, 8, 8), torch.ones(1, 2, 8, 8)
    maps_s, maps_t = torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 8)
    maps_s[0, 1, 2, 2] = 1.0  # where a keypoint was: source features removed, nothing put back
    maps_t[0, 2, 5, 6] = 1.0  # where a keypoint is: the target's features
    maps_t[0, 0, 4, 4] = 0.25
    out = transport(source + 3.0, target, maps_s, maps_t)
    assert torch.all(out[0, :, 2, 2] == 0.0) and torch.all(out[0, :, 5, 6] == 1.0)
    assert torch.allclose(out[0, :, 4, 4], torch.full((2,), 0.75 * 3.0 + 0.25))
    assert float(out[0, :, 0, 0].min()) == 3.0  # far from every keypoint: the source


def test_carry_moves_a_keypoints_patch_with_it():
    """One keypoint moved by whole cells: where it lands, the carried features are the source's from
    where it was; where it was, the source features are gone."""
    image, cells = 32, 8
    features = torch.rand(1, 4, cells, cells, generator=torch.Generator().manual_seed(0))
    centres = cell_centres(cells, image)
    was = torch.tensor([[[centres[2], centres[3]]]])  # cell (row 3, col 2)
    now = torch.tensor([[[centres[5], centres[1]]]])  # cell (row 1, col 5)
    out = carry(features, was, now, sigma=0.05, image_size=image)
    torch.testing.assert_close(out[0, :, 1, 5], features[0, :, 3, 2], atol=1e-4, rtol=0)
    assert float(out[0, :, 3, 2].abs().max()) < 1e-4
    torch.testing.assert_close(
        carry(features, was, was, 0.05, image),
        transport(features, features, *[gaussian_maps(was, cells, cells, 0.05, image)] * 2),
    )


def test_rendering_with_unmoved_keypoints_is_the_bottleneck_drawing_of_the_same_frame():
    model = small()
    model.eval()
    It = batch()[0]
    kp = model.detect(It)
    torch.testing.assert_close(model.render(It, kp.xy, kp), model.draw(kp, kp), atol=1e-5, rtol=0)


@pytest.mark.slow
def test_it_learns_the_keypoint_forward_model_on_a_handful_of_transitions():
    """Frozen detector on fixed frames: the forward error of the graph falls more than tenfold."""
    model = small()
    It, It1, u = batch(5)
    for p in model.image_parameters():
        p.requires_grad_(False)
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=3e-3)
    torch.manual_seed(0)
    errors = []
    for _ in range(300):
        out = model(It, It1, u)
        opt.zero_grad()
        out.losses["fwd"].backward()
        opt.step()
        errors.append(float(out.losses["fwd"].detach()))
    assert errors[-1] < errors[0] / 10, (errors[0], errors[-1])


def test_contrastive_candidates_are_the_other_frames_of_the_episode_or_of_the_others():
    """Two episodes, runs of two consecutive pushes: columns are [frames t of the 4 samples, frames t + 1]."""
    episode, t = torch.tensor([0, 0, 1, 1]), torch.tensor([3, 4, 0, 1])
    # frames per column: (0,3) (0,4) (1,0) (1,1) | (0,4) (0,5) (1,1) (1,2); columns 4 and 6 repeat 1 and 3
    positive, allowed = losses.candidates(episode, t, "episode")
    assert positive.tolist() == [1, 5, 3, 7]  # a repeated frame is scored once, at its first column
    assert allowed[0].nonzero().flatten().tolist() == [0, 1, 5]  # frames 3 (itself at t), 4 (positive), 5
    assert allowed[3].nonzero().flatten().tolist() == [2, 3, 7]
    others = losses.candidates(episode, t, "others")[1]
    assert others[0].nonzero().flatten().tolist() == [1, 2, 3, 7]  # the positive and episode 1's frames
    both = losses.candidates(episode, t, "both")[1]
    assert both[0].nonzero().flatten().tolist() == [0, 1, 2, 3, 5, 7]
    nodes = torch.randn(8, 3, 5)
    predicted = nodes[positive] + 0.01 * torch.randn(4, 3, 5)
    right = losses.contrastive(predicted, nodes, positive, allowed, 0.1)
    wrong = losses.contrastive(predicted, nodes, torch.tensor([0, 4, 2, 6]), allowed, 0.1)
    assert float(right) < 0.1 < float(wrong)


def test_the_rollout_loss_feeds_predictions_back_along_an_episode():
    """Three consecutive pushes of one episode and one lone sample: the loss is the mean of the two
    fed-back steps' forward errors, computed here by hand."""
    model = small("kinet-deterministic")
    model.eval()
    It, It1, u = batch()
    It, It1, u = It[:4], It1[:4], u[:4]
    episode, t = torch.tensor([5, 5, 5, 9]), torch.tensor([0, 1, 2, 0])
    assert losses.successors(episode, t).tolist() == [1, 2, -1, -1]
    with torch.no_grad():
        out = model(It, It1, u, episode, t)
        target = out.kpt1.xy
        graph = model.graph(out.kpt)
        first = model.predict(graph, u).xy_next
        second = model.predict(model.node_encoder(first[:2], graph.visual[:2]), u[1:3]).xy_next
        third = model.predict(model.node_encoder(second[:1], graph.visual[:1]), u[2:3]).xy_next
        expected = (losses.forward_error(second, target[1:3]) + losses.forward_error(third, target[2:3])) / 2
        assert float(out.losses["rollout"]) == pytest.approx(float(expected), rel=1e-5)
        assert float(model(It, It1, u).losses["rollout"]) == 0.0  # no episode ids: no successors


def runs_batch(seed: int = 2):
    """Two runs of two consecutive pushes: I_t+1 of samples 0 and 2 is I_t of samples 1 and 3."""
    g = torch.Generator().manual_seed(seed)
    frames = torch.rand(2, 3, 3, S, S, generator=g)  # (run, frame of the run, ...)
    It = torch.cat([frames[0, :2], frames[1, :2]])
    It1 = torch.cat([frames[0, 1:], frames[1, 1:]])
    return It, It1, torch.rand(B, 4, generator=g) * 2 - 1, torch.tensor([3, 3, 8, 8]), torch.tensor([0, 1, 4, 5])


def test_a_frame_two_transitions_share_is_detected_once_with_the_same_losses_and_gradients(monkeypatch):
    It, It1, u, episode, t = runs_batch()
    frames, index = kinet.distinct_frames(It, It1, losses.successors(episode, t))
    assert len(frames) == 6 and torch.equal(frames[index], torch.cat([It, It1]))

    def run() -> tuple[dict[str, float], list[torch.Tensor]]:
        model = small()
        torch.manual_seed(5)  # the edge samples
        out = model(It, It1, u, episode, t)
        out.losses["total"].backward()
        return {k: float(v.detach()) for k, v in out.losses.items()}, [p.grad for p in model.parameters()]

    shared, shared_grads = run()
    monkeypatch.setattr(kinet, "distinct_frames", lambda a, b, successor: (torch.cat([a, b]), torch.arange(2 * len(a))))
    every, every_grads = run()
    assert shared == pytest.approx(every, rel=1e-6)
    scale = max(float(g.abs().max()) for g in every_grads)  # a conv bias before a norm has only rounding noise
    for a, b in zip(shared_grads, every_grads):
        assert torch.allclose(a, b, rtol=1e-3, atol=1e-5 * scale)


def test_a_successor_whose_pixels_differ_keeps_its_own_frame():
    It, It1, u, episode, t = runs_batch()
    It = It.clone()
    It[1, 0, 0, 0] += 0.5  # sample 1's start is no longer sample 0's end
    frames, index = kinet.distinct_frames(It, It1, losses.successors(episode, t))
    assert len(frames) == 7 and torch.equal(frames[index], torch.cat([It, It1]))


def test_the_encoders_norm_is_instance_norm():
    block = conv_block(3, 8)
    reference = torch.nn.InstanceNorm2d(8, affine=True)
    reference.load_state_dict(block[1].state_dict())  # the same parameters under the same names
    with torch.no_grad():
        reference.weight.uniform_(0.5, 2.0), reference.bias.uniform_(-1, 1)
        block[1].load_state_dict(reference.state_dict())
        x = block[0](torch.rand(2, 3, 16, 16))
        assert torch.allclose(block[1](x), reference(x), atol=1e-5)


def test_under_bfloat16_autocast_the_images_run_in_bfloat16_and_the_graph_in_float32():
    model = small()
    It, It1, u, episode, t = runs_batch()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = model(It, It1, u, episode, t)
    assert out.rendered.dtype == torch.bfloat16 and out.kpt.features.dtype == torch.bfloat16
    assert out.kpt.xy.dtype == torch.float32 and out.prediction.xy_next.dtype == torch.float32
    assert all(v.dtype == torch.float32 for v in out.losses.values())
    full = small()(It, It1, u, episode, t)
    assert float(out.losses["rec"].detach()) == pytest.approx(float(full.losses["rec"].detach()), rel=0.05)


@pytest.mark.parametrize("map_size", [16, 8, 4])
def test_the_subpixel_decoder_draws_full_frames_with_no_conv_at_full_resolution(map_size):
    widths = {}
    for last in ("subpixel", "upsample"):
        decoder = Decoder(8, 32, map_size, last)
        sides = []
        for layer in decoder.modules():
            if isinstance(layer, torch.nn.Conv2d):
                layer.register_forward_hook(lambda _m, _i, out, sides=sides: sides.append(out.shape[-1]))
        image = decoder(torch.rand(2, 8, map_size, map_size))
        assert image.shape == (2, 3, 32, 32)
        widths[last] = max(sides)
    assert widths == {"subpixel": 16, "upsample": 32}


def test_a_pair_mlp_split_by_columns_is_the_mlp_on_the_concatenated_pairs():
    torch.manual_seed(0)
    net = mlp([2 * 5 + 3, 16, 4])
    nodes, edges = torch.randn(2, 6, 5, requires_grad=True), torch.randn(2, 6, 6, 3)
    pairs = torch.cat([nodes[:, :, None].expand(2, 6, 6, 5), nodes[:, None].expand(2, 6, 6, 5), edges], dim=-1)
    reference = net(pairs)
    split = pairwise(net, nodes, edges)
    assert split.shape == (2, 6, 6, 4) and torch.allclose(split, reference, atol=1e-5)
    assert (split[0, 1, 2] - net(torch.cat([nodes[0, 1], nodes[0, 2], edges[0, 1, 2]]))).abs().max() < 1e-5
    grads = [torch.autograd.grad(out.square().sum(), [nodes, *net.parameters()]) for out in (reference, split)]
    assert all(torch.allclose(a, b, atol=1e-4) for a, b in zip(*grads))


def test_a_weighted_pair_sum_before_the_last_linear_is_the_sum_of_the_pair_mlp():
    torch.manual_seed(0)
    net = mlp([2 * 5 + 3, 16, 8, 4])
    nodes, edges = torch.randn(3, 6, 5, requires_grad=True), torch.randn(1, 6, 6, 3)
    weight = torch.rand(3, 6, 6) * (1 - torch.eye(6))
    reference = (weight[..., None] * pairwise(net, nodes, edges)).sum(dim=2)
    summed = pairwise_sum(net, nodes, edges, weight)
    assert summed.shape == (3, 6, 4) and torch.allclose(summed, reference, atol=1e-5)
    # a row of zero weights receives nothing, not the last layer's bias
    assert pairwise_sum(net, nodes, edges, torch.zeros(3, 6, 6)).abs().max() == 0
    grads = [torch.autograd.grad(out.square().sum(), [nodes, *net.parameters()]) for out in (reference, summed)]
    assert all(torch.allclose(a, b, atol=1e-4) for a, b in zip(*grads))
    with pytest.raises(ConfigError, match="hidden layer"):  # one Linear would be applied as first and last
        pairwise_sum(mlp([2 * 5 + 3, 4]), nodes, edges, weight)


def test_with_push_messages_a_keypoint_feels_a_push_it_is_not_near_through_its_neighbour():
    """Only the messages differ: keypoint 0's update reads the push relative to itself either way, so a
    change to where the push runs relative to keypoint 1 alone reaches keypoint 0 only by its message."""
    It, _, _ = batch()
    for options, reached in (({}, False), ({"push_messages": True}, True)):
        model = small(**options).eval()
        graph = model.encode(It[:1])
        u = torch.tensor([[0.1, 0.1, 0.3, 0.3]])
        plain = model.predict(graph, u).xy_next[0, 0]
        moved = type(graph)(graph.xy.clone(), graph.visual, graph.nodes, graph.edges)
        moved.xy[0, 1] += 0.2  # keypoint 1's u - x_1 changes; its node embedding and the edges stay as they were
        assert torch.allclose(model.predict(moved, u).xy_next[0, 0] - moved.xy[0, 0], plain - graph.xy[0, 0]) != reached

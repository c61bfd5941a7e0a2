"""Every SPEC formula against values computed by hand."""

from __future__ import annotations

import math

import pytest
import torch

from idsrl.core import formulas as fm

# Two critics (rows) x three candidates (columns):
#   mu = [2, 2, 2], var = [1, 0, 4], sigma = [1, 0, 2].
Q = torch.tensor([[1.0, 2.0, 4.0], [3.0, 2.0, 0.0]])


def test_ensemble_mean_var_eq3_uses_1_over_n() -> None:
    mu, var = fm.ensemble_mean_var(Q, dim=0)
    assert mu.tolist() == [2.0, 2.0, 2.0]
    assert var.tolist() == [1.0, 0.0, 4.0]


def test_regret_surrogate_eq4() -> None:
    mu = torch.tensor([2.0, 2.0, 2.0])
    sigma = torch.tensor([1.0, 0.0, 2.0])
    # max_j (mu + sigma) = 4; mu - sigma = [1, 2, 0]  ->  Delta = [3, 2, 4]
    assert fm.regret_surrogate(mu, sigma, lam=1.0).tolist() == [3.0, 2.0, 4.0]
    # lam = 0: Delta = max mu - mu = 0 everywhere
    assert fm.regret_surrogate(mu, sigma, lam=0.0).tolist() == [0.0, 0.0, 0.0]


def test_information_gain_eq5() -> None:
    got = fm.information_gain(torch.tensor([1.0, 0.0, 4.0]))
    assert got.tolist() == pytest.approx([math.log(2), 0.0, math.log(5)])


def test_information_ratio_eq6() -> None:
    delta = torch.tensor([3.0, 2.0, 4.0])
    info = torch.tensor([math.log(2), 0.0, math.log(5)])
    got = fm.information_ratio(delta, info, eta=10.0)
    assert got.tolist() == pytest.approx(
        [9 - 10 * math.log(2), 4.0, 16 - 10 * math.log(5)], abs=1e-5
    )


@pytest.mark.parametrize(
    ("eta", "winner"),
    [
        (0.0, 1),  # Psi = [9, 4, 16]: the conservative (zero-variance) candidate
        (5.0, 1),  # Psi = [5.53, 4, 7.95]
        (10.0, 2),  # Psi = [2.07, 4, -0.09]: information now outweighs regret
    ],
)
def test_ids_selects_the_right_candidate(eta: float, winner: int) -> None:
    assert int(fm.ids_scores(Q, lam=1.0, eta=eta).argmin()) == winner


def test_eta_zero_is_the_conservative_choice() -> None:
    # With eta = 0 the argmin of Delta^2 is the argmax of the lower bound mu - lam*sigma.
    g = torch.Generator().manual_seed(0)
    for _ in range(20):
        q = torch.randn(5, 7, generator=g) * 3
        mu, var = fm.ensemble_mean_var(q)
        lower = mu - 0.5 * var.sqrt()
        assert int(fm.ids_scores(q, lam=0.5, eta=0.0).argmin()) == int(lower.argmax())


def test_selection_is_invariant_to_candidate_order() -> None:
    g = torch.Generator().manual_seed(1)
    q = torch.randn(8, 6, generator=g)
    scores = fm.ids_scores(q, lam=1.0, eta=1.0)
    perm = torch.randperm(6, generator=g)
    permuted = fm.ids_scores(q[:, perm], lam=1.0, eta=1.0)
    assert torch.allclose(permuted, scores[perm])
    assert int(perm[permuted.argmin()]) == int(scores.argmin())


def test_ucb_scores() -> None:
    # mean + 1 * std = [3, 2, 4] -> UCB picks candidate 2
    assert fm.ucb_scores(Q, lam=1.0).tolist() == [3.0, 2.0, 4.0]
    assert int(fm.ucb_scores(Q, lam=1.0).argmax()) == 2
    assert fm.ucb_scores(Q, lam=0.0).tolist() == [2.0, 2.0, 2.0]


def test_scale_free_ids_terms_and_scores_eq6_in_units_of_s() -> None:
    mu, var = fm.ensemble_mean_var(Q, dim=0)  # mu = [2, 2, 2], var = [1, 0, 4]
    # s = 2: Delta = [3, 2, 4] / 2; I = log(1 + var / 4)
    delta, info = fm.scale_free_ids_terms(mu, var, lam=1.0, scale=2.0)
    assert delta.tolist() == [1.5, 1.0, 2.0]
    assert info.tolist() == pytest.approx([math.log(1.25), 0.0, math.log(2.0)])
    got = fm.scale_free_ids_scores(Q, lam=1.0, eta=1.0, scale=2.0)
    assert got.tolist() == pytest.approx([2.25 - math.log(1.25), 1.0, 4.0 - math.log(2.0)])
    # s = 1 is eq. 6 itself, bit for bit (the default --ids-scale none relies on it).
    g = torch.Generator().manual_seed(2)
    q = torch.randn(8, 6, generator=g) * 50
    assert torch.equal(fm.scale_free_ids_scores(q, 0.1, 1.0, 1.0), fm.ids_scores(q, 0.1, 1.0))


def test_scale_free_ids_scores_do_not_depend_on_the_q_scale() -> None:
    # Eq. 6 drifts towards the highest lower bound as Q grows; eq. 6 of Q/s does not move.
    q = torch.tensor([[1.0, 5.0, 2.0], [3.0, 1.0, 2.0]])  # mu = [2, 3, 2], sigma = [1, 2, 0]
    assert int(fm.ids_scores(q, 1.0, 10.0).argmin()) == 1  # Psi = [9.07, -0.09, 9]
    assert int(fm.ids_scores(3 * q, 1.0, 10.0).argmin()) == 2  # [120.97, 107.89, 81]
    for c in (0.01, 3.0, 1000.0):
        scaled = fm.scale_free_ids_scores(c * q, 1.0, 10.0, c * 1.0)
        assert torch.allclose(scaled, fm.scale_free_ids_scores(q, 1.0, 10.0, 1.0), atol=1e-4)


def test_running_mean_update_is_the_mean_then_an_ema() -> None:
    m = torch.tensor(0.0)
    values = [2.0, 4.0, 6.0]
    seen = []
    for t, x in enumerate(values, start=1):
        m = fm.running_mean_update(m, torch.tensor(x), t, horizon=2)
        seen.append(float(m))
    # m1 = 2; m2 = (2 + 4) / 2 = 3; then rate 1/2: m3 = 3 + (6 - 3) / 2 = 4.5
    assert seen == [2.0, 3.0, 4.5]
    m = torch.tensor(123.0)  # whatever the start, m1 = x1 and then the exact mean
    for t, x in enumerate(values, start=1):
        m = fm.running_mean_update(m, torch.tensor(x), t, horizon=1000)
    assert float(m) == 4.0


def test_entropy_estimate() -> None:
    zero = torch.zeros(2)
    # u = mean = 0, std = 1: -log N(0; 0, 1) = log(2 pi) / 2 per dimension, Jacobian 1.
    got = fm.entropy_estimate(zero, zero, zero)
    assert float(got) == pytest.approx(math.log(2 * math.pi))
    # A narrow Gaussian at 0 hardly feels tanh: the mean estimate is the Gaussian entropy.
    g = torch.Generator().manual_seed(0)
    log_std = torch.full((1,), math.log(0.01))
    u = 0.01 * torch.randn(20_000, 1, generator=g)
    estimate = float(fm.entropy_estimate(u, torch.zeros(1), log_std).mean())
    assert estimate == pytest.approx(0.5 * math.log(2 * math.pi * math.e * 0.01**2), abs=0.02)


def test_action_spread() -> None:
    # dim 0: 0 and 0.5 -> std 0.25; dim 1: 1 and -1 -> std 1; mean 0.625
    actions = torch.tensor([[0.0, 1.0], [0.5, -1.0]])
    assert float(fm.action_spread(actions)) == 0.625
    assert float(fm.action_spread(actions[:1])) == 0.0


def test_picks_a_maximum() -> None:
    values = torch.tensor([1.0, 3.0, 3.0, 2.0])
    got = [float(fm.picks_a_maximum(values, torch.tensor(i))) for i in range(4)]
    assert got == [0.0, 1.0, 1.0, 0.0]  # a tie for the maximum counts


def test_squashed_gaussian_log_prob_matches_change_of_variables() -> None:
    mean = torch.tensor([[0.3, -1.0]])
    log_std = torch.tensor([[-0.5, 0.2]])
    u = torch.tensor([[0.7, -2.0]])
    normal = torch.distributions.Normal(mean, log_std.exp())
    by_hand = (normal.log_prob(u) - torch.log(1 - torch.tanh(u) ** 2)).sum(-1)
    assert torch.allclose(fm.squashed_gaussian_log_prob(u, mean, log_std), by_hand, atol=1e-5)


def test_squashed_gaussian_log_prob_is_finite_where_tanh_saturates() -> None:
    u = torch.tensor([[30.0]])
    got = fm.squashed_gaussian_log_prob(u, torch.tensor([[30.0]]), torch.tensor([[0.0]]))
    # log N(0) - log(1 - tanh^2(30)) with 1 - tanh^2(u) ~ 4 exp(-2u)
    expected = -0.5 * math.log(2 * math.pi) - (math.log(4) - 60.0)
    assert torch.isfinite(got).all()
    assert got.item() == pytest.approx(expected, rel=1e-5)


def test_randomized_ensemble_target_by_hand() -> None:
    reward = torch.tensor([1.0, 0.5])
    terminated = torch.tensor([0.0, 1.0])
    next_q = torch.tensor([[[10.0, 4.0]], [[8.0, 6.0]]])  # [M=2, N=1, B=2]
    entropy = torch.tensor([[[1.0, 1.0]], [[0.5, 2.0]]])
    # soft values [[9, 3], [7.5, 4]] -> min over M = [7.5, 3]
    y = fm.randomized_ensemble_target(reward, terminated, 0.9, next_q, entropy)
    assert y.shape == (1, 2)
    assert y[0, 0].item() == pytest.approx(1.0 + 0.9 * 7.5)
    # terminated: no bootstrap at all
    assert y[0, 1].item() == pytest.approx(0.5)


def test_truncation_bootstraps() -> None:
    # A truncated (time-limit) transition has terminated = 0, so it bootstraps.
    y = fm.randomized_ensemble_target(
        torch.tensor([0.0]), torch.tensor([0.0]), 0.5, torch.tensor([[[4.0]]]), torch.zeros(1)
    )
    assert y.item() == pytest.approx(2.0)


def test_target_variance_and_stop_probability() -> None:
    y = torch.tensor([[1.0, 0.0], [3.0, 4.0]])  # per-sample variance across members: [1, 4]
    v = fm.target_variance(y)
    assert v.item() == pytest.approx(2.5)
    assert fm.stop_probability(torch.tensor(0.0)).item() == pytest.approx(1.0)
    assert fm.stop_probability(torch.tensor(1e6)).item() == pytest.approx(0.5)
    p = fm.stop_probability(torch.tensor(2.0), scale=2.0).item()
    assert p == pytest.approx(1 / (1 + math.e) + 0.5)
    assert fm.target_variance(torch.tensor([[5.0, 7.0]])).item() == 0.0  # one member


def test_sunrise_backup_weight() -> None:
    w = fm.sunrise_backup_weight(torch.tensor([0.0, 0.05, 10.0]), temperature=20.0)
    assert w.tolist() == pytest.approx([1.0, 1 / (1 + math.e) + 0.5, 0.5], abs=1e-6)


def test_masked_mean_normalisations() -> None:
    loss = torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    mask = torch.tensor([[1.0, 0.0, 1.0, 1.0]])
    assert fm.masked_mean(loss, mask, "mean").item() == pytest.approx(8.0 / 4)
    assert fm.masked_mean(loss, mask, "sunrise").item() == pytest.approx(8.0 / (3 + 1))
    with pytest.raises(ValueError):
        fm.masked_mean(loss, mask, "median")


def test_critic_loss_by_hand() -> None:
    q = torch.tensor([[[1.0, 2.0], [0.0, 0.0]]])  # [N=1, C=2, B=2]
    y = torch.tensor([[2.0, 4.0]])
    mask = torch.tensor([[1.0, 1.0]])
    # critic 0: errors [1, 4] -> mean 2.5; critic 1: [4, 16] -> mean 10
    assert fm.critic_loss(q, y, mask).item() == pytest.approx(12.5)
    weight = torch.tensor([1.0, 0.5])
    # critic 0: [1, 2] -> 1.5; critic 1: [4, 8] -> 6
    assert fm.critic_loss(q, y, mask, weight=weight).item() == pytest.approx(7.5)
    masked = torch.tensor([[0.0, 1.0]])
    # sunrise normalisation: (4 + 16) / (1 + 1)
    assert fm.critic_loss(q, y, masked, "sunrise").item() == pytest.approx(2.0 + 8.0)


def test_actor_and_temperature_losses_by_hand() -> None:
    log_pi = torch.tensor([[-1.0, -2.0], [0.0, 1.0]])
    q = torch.tensor([[3.0, 5.0], [1.0, 1.0]])
    alpha = torch.tensor([0.5, 2.0])
    mask = torch.ones(2, 2)
    # member 0: 0.5*[-1,-2] - [3,5] = [-3.5, -6] -> -4.75; member 1: [0,2] - 1 = [-1, 1] -> 0
    assert fm.actor_loss(log_pi, q, alpha, mask).item() == pytest.approx(-4.75)
    log_alpha = torch.tensor([0.0, math.log(2.0)])
    # -log_alpha * (log_pi - 1): member 0 zero; member 1: -log2 * mean([-1, 0]) = log2 / 2
    got = fm.temperature_loss(log_alpha, log_pi, -1.0, mask).item()
    assert got == pytest.approx(math.log(2) / 2)


def test_softplus_by_hand_and_at_any_tensor_length() -> None:
    x = torch.tensor([-30.0, -1.0, 0.0, 2.0, 40.0])
    by_hand = [math.exp(-30.0), math.log(1 + math.exp(-1.0)), math.log(2.0),
               2.0 + math.log(1 + math.exp(-2.0)), 40.0]  # fmt: skip
    assert fm.softplus(x).tolist() == pytest.approx(by_hand, rel=1e-6)
    # The same element gives the same bits whatever the tensor's length (a seed's slice of
    # a batched learner against its lone run), which torch's softplus kernel does not.
    torch.set_num_threads(1)
    y = torch.linspace(-6.0, 6.0, 96)
    for n in (1, 5, 17, 36, 50):
        assert torch.equal(fm.softplus(y[:n]), fm.softplus(y)[:n])

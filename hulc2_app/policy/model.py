"""The HULC policy (Mees et al. 2022) at CPU widths: plan recognition and proposal over a discrete latent plan,
language and image goals in one latent goal space, and a recurrent action decoder.

A frame's inputs (feature or state parts, config.input_parts) are standardised and each projected by an MLP
with a LayerNorm; the projections side by side are the frame's embedding. Plan recognition (the posterior)
is a bidirectional transformer over the window's embeddings with learned positions, averaged over the real
frames, giving 32 categoricals x 32 classes; plan proposal (the prior) is an MLP on the first frame and the
latent goal. Training decodes a straight-through sample of the posterior and pulls prior and posterior
together by balanced KL. The decoder is a GRU over [frame embedding, plan and goal]: the whole frame's
embedding, not only the gripper camera's as in the paper, since our static features come from the affordance
model, which knows where the objects are, and after a replan the decoder has nothing else to find them by.
Plan and goal are constant over a window, so their share of the GRU's input is projected once per window (a
linear map before the GRU's own, as the paper's direct input but of rank decoder_hidden). The 6 arm actions
are a discretised logistic mixture (CALVIN's, 256 bins over [-1, 1]); the gripper a 2-way classifier. The
contrastive visuo-lingual loss aligns the recognised window with its instruction's latent goal (CLIP-style
over the batch's language windows).

At inference reset() then step(): one GRU cell per step, its state carried, and a new plan from the proposal
network every replan_every steps (the paper: 30).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from hulc2_app.policy.config import PolicyConfig

ARM = 6  # the rel action's position and rotation dims; the 7th is the gripper
INPUT_CLAMP = 10.0  # standardised inputs beyond 10 std (a light never toggled in training) are clipped


def _mlp(sizes: list[int], norm: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    if norm:
        layers.append(nn.LayerNorm(sizes[-1]))
    return nn.Sequential(*layers)


class FrameEncoder(nn.Module):
    """Per-frame inputs (..., D) -> embedding (..., frame_dim): standardised, one MLP + LayerNorm per part."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.widths = [w for _, w in config.input_parts]
        total = sum(self.widths)
        self.register_buffer("mean", torch.zeros(total))
        self.register_buffer("std", torch.ones(total))
        self.parts = nn.ModuleList(_mlp([w, config.part_hidden, config.part_dim], norm=True) for w in self.widths)

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        x = ((inputs - self.mean) / self.std).clamp(-INPUT_CLAMP, INPUT_CLAMP)
        return torch.cat([mlp(p) for mlp, p in zip(self.parts, x.split(self.widths, -1), strict=True)], -1)


class PlanRecognition(nn.Module):
    """The window's embeddings (B, T, F) and mask -> plan logits (B, C, K) and the pooled features (B, d_model)."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.shape = (config.categoricals, config.classes)
        self.project = nn.Linear(config.frame_dim, config.d_model)
        self.positions = nn.Parameter(torch.randn(config.positions, config.d_model) * 0.02)
        layer = nn.TransformerEncoderLayer(config.d_model, config.heads, config.feedforward, dropout=0.0,
                                           batch_first=True)
        self.transformer = nn.TransformerEncoder(layer, config.layers, enable_nested_tensor=False)
        self.out = nn.Linear(config.d_model, config.plan_dim)

    def forward(self, emb: torch.Tensor, mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.project(emb) + self.positions[:emb.shape[1]]
        h = self.transformer(h, src_key_padding_mask=~mask)
        weights = mask.unsqueeze(-1).to(h.dtype)
        pooled = (h * weights).sum(1) / weights.sum(1).clamp(min=1.0)
        return self.out(pooled).view(-1, *self.shape), pooled


class ActionDecoder(nn.Module):
    """GRU over [frame embedding, projected plan and goal] -> arm mixture (3 x (B, T, 6, M)) and gripper logits."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.mixtures, self.log_scale_min = config.mixtures, config.log_scale_min
        self.context = nn.Linear(config.plan_dim + config.goal_dim, config.decoder_hidden)
        self.gru = nn.GRU(config.frame_dim + config.decoder_hidden, config.decoder_hidden, config.decoder_layers,
                          batch_first=True)
        self.arm = nn.Linear(config.decoder_hidden, 3 * ARM * config.mixtures)
        self.gripper = nn.Linear(config.decoder_hidden, 2)
        with torch.no_grad():
            _init_arm(self.arm, config.mixtures, config.log_scale_min)

    def forward(self, emb: torch.Tensor, context: torch.Tensor, hidden: torch.Tensor | None = None
                ) -> tuple[tuple[torch.Tensor, ...], torch.Tensor, torch.Tensor]:
        """emb (B, T, F), context (B, H) from self.context; returns (mixture, gripper logits, GRU state)."""
        x = torch.cat([emb, context.unsqueeze(1).expand(-1, emb.shape[1], -1)], -1)
        out, hidden = self.gru(x, hidden)
        logits, means, log_scales = self.arm(out).view(*out.shape[:2], ARM, 3, self.mixtures).unbind(-2)
        return (logits, means, log_scales.clamp(min=self.log_scale_min)), self.gripper(out), hidden


def _init_arm(head: nn.Linear, mixtures: int, log_scale: float) -> None:
    """The arm head's starting mixture: means spread over [-1, 1], the narrowest scales allowed, outputs nearly
    independent of the input. The likelihood of scripted play's exact values wants narrow components there, and
    from the default init the first steps went to moving the head's outputs that far (validation NLL 15.7
    against 11.9 from this init at step 200, measured at the paper's scale floor)."""
    head.weight.mul_(0.1)
    bias = head.bias.view(ARM, 3, mixtures)
    bias[:, 0] = 0.0
    bias[:, 1] = torch.linspace(-1, 1, mixtures)
    bias[:, 2] = log_scale


def logistic_mixture_nll(actions: torch.Tensor, logits: torch.Tensor, means: torch.Tensor, log_scales: torch.Tensor,
                         bins: int) -> torch.Tensor:
    """Negative log-likelihood (..., A) of actions in [-1, 1] under a discretised logistic mixture (PixelCNN++'s,
    as CALVIN uses it): the mass of the action's bin, the edge bins taking the tails."""
    x = actions.unsqueeze(-1)
    centred = x - means
    inv_scale = torch.exp(-log_scales)
    half_bin = 1.0 / (bins - 1)
    plus, minus = inv_scale * (centred + half_bin), inv_scale * (centred - half_bin)
    cdf_delta = torch.sigmoid(plus) - torch.sigmoid(minus)
    mid = inv_scale * centred
    log_pdf_mid = mid - log_scales - 2.0 * F.softplus(mid) - math.log((bins - 1) / 2)
    inner = torch.where(cdf_delta > 1e-5, torch.log(cdf_delta.clamp(min=1e-12)), log_pdf_mid)
    log_probs = torch.where(x < -0.999, plus - F.softplus(plus), torch.where(x > 0.999, -F.softplus(minus), inner))
    return -torch.logsumexp(log_probs + F.log_softmax(logits, -1), -1)


def mixture_action(logits: torch.Tensor, means: torch.Tensor, log_scales: torch.Tensor, mode: str,
                   generator: torch.Generator | None = None) -> torch.Tensor:
    """An arm action (..., A) in [-1, 1]: "sample" (a component by Gumbel-max, then the logistic), "mode" (the mean
    of the most likely component) or "mean" (the mixture's mean)."""
    if mode == "mode":
        return means.gather(-1, logits.argmax(-1, keepdim=True)).squeeze(-1).clamp(-1, 1)
    if mode == "mean":
        return (logits.softmax(-1) * means.clamp(-1, 1)).sum(-1)
    u = torch.rand(logits.shape, generator=generator).clamp(1e-5, 1 - 1e-5)
    component = (logits - torch.log(-torch.log(u))).argmax(-1, keepdim=True)
    mean, log_scale = means.gather(-1, component).squeeze(-1), log_scales.gather(-1, component).squeeze(-1)
    v = torch.rand(mean.shape, generator=generator).clamp(1e-5, 1 - 1e-5)
    return (mean + torch.exp(log_scale) * (torch.log(v) - torch.log1p(-v))).clamp(-1, 1)


def straight_through(logits: torch.Tensor, sample: bool = True, generator: torch.Generator | None = None
                     ) -> torch.Tensor:
    """One-hot plans (B, C, K) from logits: sampled (or the most likely class) with straight-through gradients."""
    probs = logits.softmax(-1)
    if sample:
        index = torch.multinomial(probs.reshape(-1, probs.shape[-1]), 1, generator=generator).view(probs.shape[:-1])
    else:
        index = probs.argmax(-1)
    hard = F.one_hot(index, probs.shape[-1]).to(probs.dtype)
    return hard + probs - probs.detach()


def balanced_kl(posterior: torch.Tensor, prior: torch.Tensor, balance: float) -> torch.Tensor:
    """KL balancing (DreamerV2, as the paper): balance * KL(sg(post) || prior) + (1 - balance) * KL(post || sg(prior)),
    summed over the categoricals, averaged over the batch."""
    def kl(p_logits: torch.Tensor, q_logits: torch.Tensor) -> torch.Tensor:
        log_p, log_q = p_logits.log_softmax(-1), q_logits.log_softmax(-1)
        return (log_p.exp() * (log_p - log_q)).sum((-1, -2)).mean()

    return balance * kl(posterior.detach(), prior) + (1 - balance) * kl(posterior, prior.detach())


class PolicyModel(nn.Module):
    """The policy: forward() is the training loss of a batch (one module, so DDP sees every part), evaluate()
    the validation figures, reset()/step() the policy acting one frame at a time."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        if not config.input_parts:
            raise ValueError("the policy config names no input parts; they come from the training data")
        self.config = config
        self.frames = FrameEncoder(config)
        self.recognition = PlanRecognition(config)
        self.proposal = _mlp([config.frame_dim + config.goal_dim, config.proposal_hidden, config.proposal_hidden,
                              config.plan_dim])
        self.language_goal = _mlp([config.language_dim, config.goal_hidden, config.goal_hidden, config.goal_dim], True)
        self.image_goal = _mlp([config.frame_dim, config.goal_hidden, config.goal_hidden, config.goal_dim], True)
        self.decoder = ActionDecoder(config)
        self.clip_project = nn.Linear(config.d_model, config.goal_dim)
        self.clip_scale = nn.Parameter(torch.tensor(math.log(1 / 0.07)))  # CLIP's initial temperature
        self.reset()

    def set_normaliser(self, mean: np.ndarray, std: np.ndarray) -> None:
        """The inputs' training mean and standard deviation (saved with the weights)."""
        self.frames.mean.copy_(torch.as_tensor(mean))
        self.frames.std.copy_(torch.as_tensor(std))

    def _prior(self, emb: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return self.proposal(torch.cat([emb, goal], -1)).view(-1, self.config.categoricals, self.config.classes)

    def goals(self, emb_last: torch.Tensor, language: torch.Tensor, is_language: torch.Tensor) -> torch.Tensor:
        """Latent goals: the instruction's for language rows, the last frame's for goal-image rows. Both encoders
        run on every row (cheap), so each gets a gradient in every step, as DDP needs."""
        return torch.where(is_language.unsqueeze(-1), self.language_goal(language), self.image_goal(emb_last))

    def forward(self, inputs: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor, language: torch.Tensor,
                is_language: torch.Tensor) -> dict[str, torch.Tensor]:
        """Training losses of a batch: inputs (B, T, D), actions (B, T, 7), mask (B, T), language (B, 384)
        (zeros on goal-image rows), is_language (B,). Returns the total `loss` and its parts."""
        c = self.config
        emb = self.frames(inputs)
        goal = self.goals(emb[:, -1], language, is_language)
        posterior, pooled = self.recognition(emb, mask)
        prior = self._prior(emb[:, 0], goal)
        plan = straight_through(posterior).flatten(1)
        mixture, gripper_logits, _ = self.decoder(emb, self.decoder.context(torch.cat([plan, goal], -1)))
        weights = mask.to(inputs.dtype)
        frames = weights.sum()
        arm_nll = (logistic_mixture_nll(actions[..., :ARM], *mixture, c.bins).mean(-1) * weights).sum() / frames
        gripper_target = (actions[..., ARM] > 0).long()
        gripper = (F.cross_entropy(gripper_logits.transpose(1, 2), gripper_target, reduction="none") * weights).sum() / frames
        kl = balanced_kl(posterior, prior, c.kl_balance)
        clip = self._clip_loss(pooled[is_language], goal[is_language])
        loss = arm_nll + gripper + c.kl_beta * kl + c.clip_weight * clip
        return {"loss": loss, "arm_nll": arm_nll, "gripper_loss": gripper, "kl": kl, "clip_loss": clip}

    def _clip_loss(self, pooled: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Symmetric InfoNCE between the recognised windows and their instructions' latent goals over the batch."""
        visual = F.normalize(self.clip_project(pooled), dim=-1)
        if len(visual) < 2:  # nothing to contrast with; still in the graph (DDP)
            return visual.sum() * 0.0
        logits = self.clip_scale.clamp(max=math.log(100.0)).exp() * visual @ F.normalize(goal, dim=-1).T
        labels = torch.arange(len(logits), device=logits.device)
        return 0.5 * (F.cross_entropy(logits, labels) + F.cross_entropy(logits.T, labels))

    @torch.no_grad()
    def evaluate(self, inputs: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor, language: torch.Tensor
                 ) -> dict[str, torch.Tensor]:
        """Per-window sums over real frames, as acting does it: the plan proposed from the first frame and the
        instruction (its most likely classes), no posterior. nll: the whole action's NLL (arm dims summed,
        plus the gripper's); gripper_correct; arm_error: mean |action - mode action| over the arm dims."""
        emb = self.frames(inputs)
        goal = self.language_goal(language)
        plan = straight_through(self._prior(emb[:, 0], goal), sample=False).flatten(1)
        mixture, gripper_logits, _ = self.decoder(emb, self.decoder.context(torch.cat([plan, goal], -1)))
        weights = mask.to(inputs.dtype)
        target = (actions[..., ARM] > 0).long()
        nll = (logistic_mixture_nll(actions[..., :ARM], *mixture, self.config.bins).sum(-1)
               + F.cross_entropy(gripper_logits.transpose(1, 2), target, reduction="none"))
        arm_error = (mixture_action(*mixture, "mean") - actions[..., :ARM]).abs().mean(-1)
        correct = (gripper_logits.argmax(-1) == target).to(inputs.dtype)
        return {name: (value * weights).sum(1) for name, value in
                (("nll", nll), ("gripper_correct", correct), ("arm_error", arm_error))} | {"frames": weights.sum(1)}

    # ---------------------------------------------------------------- acting
    def reset(self, seed: int | None = None) -> None:
        """Forget the plan and the decoder's state: the next step starts a new rollout (seed: its sampling)."""
        self._hidden: torch.Tensor | None = None
        self._context: torch.Tensor | None = None
        self.steps = 0
        self.replans = 0
        self._generator = torch.Generator().manual_seed(seed) if seed is not None else None

    @torch.no_grad()
    def encode_language(self, embedding: np.ndarray) -> torch.Tensor:
        """The latent goal (1, goal_dim) of an instruction's sentence embedding."""
        return self.language_goal(self._row(embedding))

    def _row(self, values: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(values, np.float32)).reshape(1, -1).to(self.frames.mean.device)

    @torch.no_grad()
    def step(self, inputs: np.ndarray, goal: torch.Tensor) -> np.ndarray:
        """The rel action (7,) in [-1, 1] for this frame's inputs (D,) towards a latent goal: a new plan from the
        proposal network every replan_every steps, then one GRU step from the carried state."""
        mode = self.config.action_mode
        emb = self.frames(self._row(inputs))
        if self.steps % self.config.replan_every == 0:
            plan = straight_through(self._prior(emb, goal), mode == "sample", self._generator).flatten(1)
            self._context = self.decoder.context(torch.cat([plan, goal], -1))
            self.replans += 1
        mixture, gripper_logits, self._hidden = self.decoder(emb.unsqueeze(1), self._context, self._hidden)
        self.steps += 1
        arm = mixture_action(*(m[0, 0] for m in mixture), mode, self._generator)
        gripper = 1.0 if gripper_logits[0, 0].argmax() == 1 else -1.0
        return np.append(arm.cpu().numpy().astype(np.float64), gripper)

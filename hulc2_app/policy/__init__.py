"""The HULC low-level policy (Mees et al. 2022): language- or goal-image-conditioned imitation of play.

config (settings, torch-free), encoders (frozen image encoders -> per-frame features), gripper_encoder
(the gripper camera's, pre-trained on play), data (a recordings
folder as per-frame arrays and language windows), windows (the window sampler), model (plan recognition and
proposal, goal encoders, action decoder), checkpoint (the run folder's format), train (`train policy`),
runs (listing and choosing policy runs), agent (the policy as an Agent); `evaluate policy`'s single-task
rollouts are evaluate/tasks.py.
"""

"""The shipped PPO planner (data only: ``policy.zip``, ``POLICY_CARD.md``, training curves)."""

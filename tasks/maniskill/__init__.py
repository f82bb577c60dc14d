"""ManiSkill standard suite: task ids, instructions, cameras and episode budgets."""

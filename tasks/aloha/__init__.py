"""ALOHA geometry suite (MuJoCo): the paper's eight real-world tasks in simulation."""

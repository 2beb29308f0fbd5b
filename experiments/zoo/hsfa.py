"""RL Zoo hyperparameters: PPO on hSFA features, the paper's settings, its four tasks.

python -m rl_zoo3.train --algo ppo --env MiniWorld-StarMazeArm-v0 --gym-packages envs \
    -conf experiments.zoo.hsfa -f logs/
"""

from experiments.zoo import hyperparameters

hyperparams = hyperparameters("hsfa")

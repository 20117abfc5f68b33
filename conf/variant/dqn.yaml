# Table 2, column mu = 0.0: conventional DQN, Figure 7a
name: dqn
mu: 0.0
mu_switch_step: null

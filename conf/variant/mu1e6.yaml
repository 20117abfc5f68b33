# Table 2, column mu = 1.0e-6: Figure 8a
name: mu1e6
mu: 1.0e-6
mu_switch_step: null

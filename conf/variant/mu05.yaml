# Table 2, column mu = 0.5: Figure 7b
name: mu05
mu: 0.5
mu_switch_step: null

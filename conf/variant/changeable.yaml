# Table 2, column mu = 1.0e-6: Figure 8b: 1e-6 while learning step < 500 (section 4.3), then 0
name: changeable
mu: 1.0e-6
mu_switch_step: 500

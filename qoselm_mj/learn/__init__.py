"""The learners: the paper's equations (ELM eq. 4-6, OS-ELM sec. 2.4, PSO eq. 2-3, the TD
target eq. 1) as small kernels, the scikit-learn-style estimators, the agents that turn
them into wheel commands (Q-OSELM sec. 2.5, PSO-ELM sec. 2.6, tabular TD), the SB3-shaped
learner API and the hand-written pursuit controller they are compared with.  Imports only
the world and the ground modules."""

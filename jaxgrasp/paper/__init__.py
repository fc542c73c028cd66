"""The paper's results: Table II, Fig. 6 and Fig. 7, and their plots."""

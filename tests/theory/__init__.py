"""The paper's mathematics: lemmas and theorems, closed forms, finite differences, exact Bayes filters."""

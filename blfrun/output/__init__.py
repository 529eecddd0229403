"""What a run or a study shows: the report, figures, comparison, notebook, animation, JUnit, publishing."""

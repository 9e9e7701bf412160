"""Property tests: claims over every input, every Scenario field, every option and every face."""

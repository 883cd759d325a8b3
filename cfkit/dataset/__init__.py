"""Datasets: recipes, labelling recordings, the partition into T_l / T_u / Q, the dataset directory format."""

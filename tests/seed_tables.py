"""The seed paper's published tables, typed in for the tests (the same values as
shared/reference/seed_tables.json, whose two corrected signs are used; test_arx.py checks the
copy against that file when it is present). Independent of the package's own copies."""

# Table 2: frequency (rad/s), cycles in the 85.485 s run, amplitude.
TABLE2 = [
    (0.147, 2, 1.17), (0.442, 6, 0.726), (0.957, 13, 0.293), (1.399, 19, 0.127),
    (1.988, 27, 0.0753), (2.798, 38, 0.0457), (3.976, 54, 0.0276), (5.670, 77, 0.0163),
    (7.952, 108, 0.00955), (10.971, 149, 0.00592), (15.978, 217, 0.00359),
]

# Table 3: least-squares means (and standard deviations) of the ARX coefficients per condition.
TABLE3 = {
    "entry5": {
        "3g": {"a": [1.5, -0.502], "b": [-0.0849, 0.148], "B": 0.224,
               "std": {"a": [0.221, 0.218], "b": [0.18, 0.197], "B": 0.327}},
        "level": {"a": [1.61, -0.611], "b": [-0.036, 0.0684], "B": 0.189,
                  "std": {"a": [0.125, 0.124], "b": [0.0497, 0.0519], "B": 0.135}},
    },
    "entry8": {
        "3g": {"a": [1.28, 0.00666, -0.288], "b": [-0.0858, 0.119, 0.0317], "B": 0.253,
               "std": {"a": [0.211, 0.218, 0.138], "b": [0.16, 0.131, 0.107], "B": 0.361}},
        "level": {"a": [1.3, 0.119, -0.422], "b": [-0.0321, 0.0459, 0.0181], "B": 0.204,
                  "std": {"a": [0.119, 0.183, 0.0794], "b": [0.0293, 0.0312, 0.0374], "B": 0.145}},
    },
}

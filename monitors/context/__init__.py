"""The context estimator: which gesture is being performed, from kinematics, causally.

classifier_inputs.py  the classifier's per-frame inputs (features, FeatureStream)
classifier.py         TCN and LSTM gesture classifiers, load_classifier
ensemble.py           GestureEnsemble: the mean of several classifiers' probabilities
nets.py               their networks and one-sample streaming forms (torch, ONNX, numpy)
markov.py             MarkovPrior: a Markov-chain prior over the classifier's output
duration.py           DurationPrior: the explicit-duration prior (the default)
priors.py             which prior, fitted how
calibration.py        temperature scaling and lead compensation of the posteriors
"""

from twin.exports import lazy

__getattr__, __dir__, __all__ = lazy(
    __name__,
    {
        "ensemble": ["GestureEnsemble"],
        "classifier": [
            "LSTMGestureClassifier",
            "TCNGestureClassifier",
            "load_classifier",
        ],
        "classifier_inputs": ["FeatureConfig", "FeatureStream", "feature_names", "features"],
        "markov": ["MarkovPrior"],
        "duration": ["DurationPrior"],
        "priors": ["fit_prior"],
        "calibration": ["TemperatureScaler"],
    },
)

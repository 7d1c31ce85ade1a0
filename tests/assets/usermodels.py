"""User dynamics models for tests (loaded as "usermodels:<factory>")."""



def drift(speed=0.1):
    """x' = x + speed * [1, ..., 1] + u[0]: a factory returning a plain callable."""
    def f(x, u):
        return x + speed + u[:, :1]
    return f


class _Declared:
    def __init__(self, gain):
        self.gain = gain

    def f(self, x, u):
        return self.gain * x + u[:, :1]

    def lipschitz(self, x_box, u_box):
        return abs(self.gain), 1.0


def declared(gain=0.5):
    """An object with f and lipschitz."""
    return _Declared(gain)


def wrong_shape():
    return lambda x, u: x[:, :1]


def explodes():
    raise RuntimeError("boom")

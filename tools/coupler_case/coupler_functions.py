"""Reference (numpy) evaluator for the OpenSim functions a CoordinateCouplerConstraint can hold.

It reads the function element exactly as OpenSim 4.6 serializes it inside
<coupled_coordinates_function> and reproduces OpenSim's calcValue / calcDerivative.
It exists so that the generated case can be checked from its files alone (check_case.py),
and as an executable specification for the Rust evaluator (see README.md). It is verified
against OpenSim's own values in functions.json.

    f = parse_function(elem)      # elem: xml.etree element <SimmSpline>, <GCVSpline>, ...
    f.value(x), f.deriv(x, 1), f.deriv(x, 2)
"""
from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import numpy as np

# OpenSim/Common/SimmMacros.h
TINY_NUMBER = 1e-7
ROUNDOFF_ERROR = 2e-13


def _nums(elem, tag, required=True):
    e = elem.find(tag)
    if e is None or e.text is None or not e.text.strip():
        if required:
            raise ValueError(f"<{elem.tag}> has no <{tag}>")
        return None
    return [float(t) for t in e.text.split()]


def _num(elem, tag, default=None):
    v = _nums(elem, tag, required=default is None)
    if v is None:
        return default
    if len(v) != 1:
        raise ValueError(f"<{elem.tag}><{tag}> must hold one number, got {v}")
    return v[0]


def _equal(a, b):
    return abs(a - b) <= ROUNDOFF_ERROR


def _segment(xs, x):
    """OpenSim's binary search (SimmSpline, PiecewiseLinearFunction): the k with
    xs[k] <= x <= xs[k+1]. At an interior knot the segment depends on the search path,
    which matters only for PiecewiseLinearFunction's derivative."""
    i, j = 0, len(xs)
    while True:
        k = (i + j) // 2
        if x < xs[k]:
            j = k
        elif x > xs[k + 1]:
            i = k
        else:
            return k


class Linear:
    # <LinearFunction><coefficients> slope intercept</coefficients>
    def __init__(self, e):
        c = _nums(e, "coefficients")
        if len(c) != 2:
            raise ValueError("LinearFunction needs 2 coefficients (slope intercept)")
        self.a, self.b = c

    def value(self, x):
        return self.a * x + self.b

    def deriv(self, x, order=1):
        return self.a if order == 1 else 0.0


class Constant:
    def __init__(self, e):
        self.v = _num(e, "value")

    def value(self, x):
        return self.v

    def deriv(self, x, order=1):
        return 0.0


class Polynomial:
    # <PolynomialFunction><coefficients>c0 c1 ... c_{n-1}</coefficients>: highest order first,
    # f(x) = c0 x^(n-1) + c1 x^(n-2) + ... + c_{n-1}  (SimTK::Function::Polynomial)
    def __init__(self, e):
        self.c = _nums(e, "coefficients")

    def value(self, x):
        v = 0.0
        for c in self.c:  # Horner
            v = v * x + c
        return v

    def deriv(self, x, order=1):
        n = len(self.c) - 1  # degree
        v = 0.0
        for i, c in enumerate(self.c):
            p = n - i  # power of this term
            if p < order:
                continue
            f = 1.0
            for k in range(order):
                f *= p - k
            v += c * f * x ** (p - order)
        return v


class SimmSpline:
    """OpenSim SimmSpline (also read for <NaturalCubicSpline>, a renamed type): the cubic
    spline of Forsythe, Malcolm & Moler (third derivative at each end matched to the cubic
    through the 4 end points), n == 2: straight line, n == 3: see calcCoefficients. Linear
    extrapolation outside [x0, x_{n-1}] with the end slopes, second derivative 0 there."""

    def __init__(self, e):
        self.x = _nums(e, "x")
        self.y = _nums(e, "y")
        if len(self.x) != len(self.y) or len(self.x) < 2:
            raise ValueError("SimmSpline needs >= 2 (x, y) pairs of equal length")
        self._coefficients()

    def _coefficients(self):  # SimmSpline::calcCoefficients, line by line
        x, y = self.x, self.y
        n = len(x)
        b, c, d = [0.0] * n, [0.0] * n, [0.0] * n
        if n == 2:
            t = max(TINY_NUMBER, x[1] - x[0])
            b[0] = b[1] = (y[1] - y[0]) / t
            self.b, self.c, self.d = b, c, d
            return
        nm1, nm2 = n - 1, n - 2
        d[0] = max(TINY_NUMBER, x[1] - x[0])
        c[1] = (y[1] - y[0]) / d[0]
        for i in range(1, nm1):
            d[i] = max(TINY_NUMBER, x[i + 1] - x[i])
            b[i] = 2.0 * (d[i - 1] + d[i])
            c[i + 1] = (y[i + 1] - y[i]) / d[i]
            c[i] = c[i + 1] - c[i]
        b[0] = -d[0]
        b[nm1] = -d[nm2]
        c[0] = 0.0
        c[nm1] = 0.0
        if n > 3:
            d31 = max(TINY_NUMBER, x[3] - x[1])
            d20 = max(TINY_NUMBER, x[2] - x[0])
            d1 = max(TINY_NUMBER, x[nm1] - x[n - 3])
            d2 = max(TINY_NUMBER, x[nm2] - x[n - 4])
            d30 = max(TINY_NUMBER, x[3] - x[0])
            d3 = max(TINY_NUMBER, x[nm1] - x[n - 4])
            c[0] = c[2] / d31 - c[1] / d20
            c[nm1] = c[nm2] / d1 - c[n - 3] / d2
            c[0] = c[0] * d[0] * d[0] / d30
            c[nm1] = -c[nm1] * d[nm2] * d[nm2] / d3
        for i in range(1, n):
            t = d[i - 1] / b[i - 1]
            b[i] -= t * d[i - 1]
            c[i] -= t * c[i - 1]
        c[nm1] /= b[nm1]
        for j in range(nm1):
            i = nm2 - j
            c[i] = (c[i] - d[i] * c[i + 1]) / b[i]
        b[nm1] = (y[nm1] - y[nm2]) / d[nm2] + d[nm2] * (c[nm2] + 2.0 * c[nm1])
        for i in range(nm1):
            b[i] = (y[i + 1] - y[i]) / d[i] - d[i] * (c[i + 1] + 2.0 * c[i])
            d[i] = (c[i + 1] - c[i]) / d[i]
            c[i] *= 3.0
        c[nm1] *= 3.0
        d[nm1] = d[nm2]
        self.b, self.c, self.d = b, c, d

    def value(self, x):
        xs, y, b, c, d = self.x, self.y, self.b, self.c, self.d
        n = len(xs)
        if x < xs[0]:
            return y[0] + (x - xs[0]) * b[0]
        if x > xs[n - 1]:
            return y[n - 1] + (x - xs[n - 1]) * b[n - 1]
        if _equal(x, xs[0]):
            return y[0]
        if _equal(x, xs[n - 1]):
            return y[n - 1]
        k = 0 if n < 3 else _segment(xs, x)
        dx = x - xs[k]
        return y[k] + dx * (b[k] + dx * (c[k] + dx * d[k]))

    def deriv(self, x, order=1):
        if order not in (1, 2):
            raise ValueError("SimmSpline derivative order must be 1 or 2")
        xs, b, c, d = self.x, self.b, self.c, self.d
        n = len(xs)
        if x < xs[0]:
            return b[0] if order == 1 else 0.0
        if x > xs[n - 1]:
            return b[n - 1] if order == 1 else 0.0
        if _equal(x, xs[0]):
            return b[0] if order == 1 else 2.0 * c[0]
        if _equal(x, xs[n - 1]):
            return b[n - 1] if order == 1 else 2.0 * c[n - 1]
        k = 0 if n < 3 else _segment(xs, x)
        dx = x - xs[k]
        if order == 1:
            return b[k] + dx * (2.0 * c[k] + 3.0 * dx * d[k])
        return 2.0 * c[k] + 6.0 * dx * d[k]


class PiecewiseLinear:
    def __init__(self, e):
        self.x = _nums(e, "x")
        self.y = _nums(e, "y")
        n = len(self.x)
        if n != len(self.y) or n < 2:
            raise ValueError("PiecewiseLinearFunction needs >= 2 (x, y) pairs")
        self.b = [(self.y[i + 1] - self.y[i]) / max(TINY_NUMBER, self.x[i + 1] - self.x[i])
                  for i in range(n - 1)]
        self.b.append(self.b[-1])

    def value(self, x):
        xs, y, b = self.x, self.y, self.b
        n = len(xs)
        if x < xs[0]:
            return y[0] + (x - xs[0]) * b[0]
        if x > xs[n - 1]:
            return y[n - 1] + (x - xs[n - 1]) * b[n - 1]
        if _equal(x, xs[0]):
            return y[0]
        if _equal(x, xs[n - 1]):
            return y[n - 1]
        k = _segment(xs, x)
        return y[k] + (x - xs[k]) * b[k]

    def deriv(self, x, order=1):
        if order > 1:
            return 0.0
        xs, b = self.x, self.b
        n = len(xs)
        if x < xs[0] or _equal(x, xs[0]):
            return b[0]
        if x > xs[n - 1] or _equal(x, xs[n - 1]):
            return b[n - 1]
        return b[_segment(xs, x)]


class GCVSpline:
    """<GCVSpline>: OpenSim refits it on load from x, y and half_order m with
    SimTK::SplineFitter::fitFromErrorVariance(2m-1, x, y, error_variance); for
    error_variance = 0 that is the natural interpolating spline of degree 2m-1
    (derivatives m..2m-2 vanish at both ends; outside [x0, x_{n-1}] a polynomial of degree
    m-1). <weights> and <coefficients> are ignored on read. Here it is written as
    s(x) = sum_j a_j x^j (j < m) + sum_i c_i |x - x_i|^(2m-1),  sum_i c_i x_i^j = 0 (j < m),
    which is that spline exactly. Degree 1: derivative at a knot is the right-hand one (and
    0 at and beyond the last knot), as SimTK's splder picks the interval x_l <= t < x_{l+1}."""

    def __init__(self, e):
        self.m = int(_num(e, "half_order"))
        ev = _num(e, "error_variance", default=0.0)
        if ev != 0.0:
            raise ValueError("GCVSpline with error_variance != 0 (smoothing) is not supported")
        self.x = np.array(_nums(e, "x"))
        y = np.array(_nums(e, "y"))
        n, m = len(self.x), self.m
        if len(y) != n or n < 2 * m:
            raise ValueError(f"GCVSpline needs >= {2 * m} (x, y) pairs")
        self.p = 2 * m - 1
        self.x0 = 0.5 * (self.x[0] + self.x[-1])
        self.h = max(1e-300, 0.5 * (self.x[-1] - self.x[0]))
        t = (self.x - self.x0) / self.h
        A = np.zeros((n + m, n + m))
        A[:n, :n] = np.abs(t[:, None] - t[None, :]) ** self.p
        for j in range(m):
            A[:n, n + j] = t ** j
            A[n + j, :n] = t ** j
        sol = np.linalg.solve(A, np.r_[y, np.zeros(m)])
        self.c, self.a = sol[:n], sol[n:]
        self.t = t
        self.y = y

    def _eval(self, x, order):
        if self.m == 1:  # linear interpolation, constant outside
            xs, ys = self.x, self.y
            if order == 0:
                return float(np.interp(x, xs, ys))
            if order > 1 or x < xs[0] or x >= xs[-1]:
                return 0.0
            l = int(np.searchsorted(xs, x, side="right")) - 1  # x_l <= x < x_{l+1}
            return float((ys[l + 1] - ys[l]) / (xs[l + 1] - xs[l]))
        u = (x - self.x0) / self.h
        p = self.p
        r = u - self.t
        if order == 0:
            v = np.sum(self.c * np.abs(r) ** p)
        else:
            f = 1.0
            for k in range(order):
                f *= p - k
            q = p - order
            v = f * np.sum(self.c * np.abs(r) ** q * (np.sign(r) ** order))
        for j in range(self.m):
            if j >= order:
                f = 1.0
                for k in range(order):
                    f *= j - k
                v += self.a[j] * f * u ** (j - order)
        return float(v) / self.h ** order

    def value(self, x):
        return self._eval(x, 0)

    def deriv(self, x, order=1):
        return self._eval(x, order)


class Multiplier:
    # <MultiplierFunction><function><INNER/></function><scale>s</scale>: s * inner(x)
    def __init__(self, e):
        fe = e.find("function")
        inner = [c for c in fe] if fe is not None else []
        if len(inner) != 1:
            raise ValueError("MultiplierFunction needs exactly one function in <function>")
        self.f = parse_function(inner[0])
        self.s = _num(e, "scale", default=1.0)

    def value(self, x):
        return self.s * self.f.value(x)

    def deriv(self, x, order=1):
        return self.s * self.f.deriv(x, order)


TYPES = {
    "LinearFunction": Linear,
    "Constant": Constant,
    "PolynomialFunction": Polynomial,
    "SimmSpline": SimmSpline,
    "NaturalCubicSpline": SimmSpline,  # OpenSim 4 reads it as SimmSpline
    "PiecewiseLinearFunction": PiecewiseLinear,
    "GCVSpline": GCVSpline,
    "MultiplierFunction": Multiplier,
}


def parse_function(elem):
    cls = TYPES.get(elem.tag)
    if cls is None:
        raise ValueError(f"unsupported coupler function <{elem.tag}>")
    return cls(elem)


def parse_function_xml(text):
    return parse_function(ET.fromstring(text))


def model_couplers(osim_path):
    """[(name, dependent, [independent], scale, function)] of the enforced
    CoordinateCouplerConstraints of a .osim file."""
    root = ET.parse(osim_path).getroot()
    out = []
    for c in root.iter("CoordinateCouplerConstraint"):
        enf = c.find("isEnforced")
        if enf is not None and enf.text.strip().lower() == "false":
            continue
        fe = c.find("coupled_coordinates_function")
        (fun,) = list(fe)
        ind = c.find("independent_coordinate_names").text.split()
        dep = c.find("dependent_coordinate_name").text.strip()
        sf = c.find("scale_factor")
        scale = float(sf.text) if sf is not None else 1.0
        out.append((c.get("name"), dep, ind, scale, parse_function(fun)))
    return out


if __name__ == "__main__":  # tiny self-test
    f = parse_function_xml("<SimmSpline><x> 0 1 2 3</x><y> 0 1 4 9</y></SimmSpline>")
    assert abs(f.value(1.5) - 2.25) < 1e-12 and math.isclose(f.deriv(1.5), 3.0)
    print("ok")

"""The model against Pinocchio: D, C q', G and q'' of N-link planar chains, independently.

Pinocchio (``pin`` on PyPI, a test-only dependency) builds the same chain from its joints and
bodies (revolute joints about z, link i along its x axis, its centre of mass ``l_ci`` from joint
i, gravity along -y) and computes the terms by its own algorithms (CRBA, RNEA, ABA).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from arms import ONE_LINK, THREE_LINK

from sea_plant import SeaModel, SeaParams

ARMS = {
    "one_link": ONE_LINK,
    "paper": SeaParams(),
    "three_link": THREE_LINK,
    "horizontal_with_inertia": SeaParams(gravity=0.0, link_inertia=[0.003, 0.002]),
}


def pinocchio_chain(params: SeaParams) -> pin.Model:
    """The planar chain of ``params`` as a Pinocchio model."""
    model = pin.Model()
    model.gravity.linear = np.array([0.0, -params.gravity, 0.0])
    parent, placement = 0, pin.SE3.Identity()
    for i in range(params.n_joints):
        joint = model.addJoint(parent, pin.JointModelRZ(), placement, f"joint{i + 1}")
        inertia = pin.Inertia(
            params.link_mass[i],
            np.array([params.link_com[i], 0.0, 0.0]),
            np.eye(3) * params.link_inertia[i],  # about the centre of mass; only zz acts
        )
        model.appendBodyToJoint(joint, inertia, pin.SE3.Identity())
        parent = joint
        placement = pin.SE3(np.eye(3), np.array([params.link_length[i], 0.0, 0.0]))
    return model


@pytest.mark.parametrize("name", sorted(ARMS))
def test_terms_equal_pinocchio(name, rng):
    params = ARMS[name]
    model, chain = SeaModel(params), pinocchio_chain(params)
    data = chain.createData()
    n = model.n
    for _ in range(20):
        q, qd, theta = rng.uniform(-3.0, 3.0, size=(3, n))
        D = pin.crba(chain, data, q)
        D = np.triu(D) + np.triu(D, 1).T  # CRBA fills the upper triangle
        G = pin.computeGeneralizedGravity(chain, data, q)
        coriolis = pin.nonLinearEffects(chain, data, q, qd) - G
        scale = 1.0 + np.abs(D).max()
        np.testing.assert_allclose(model.mass_matrix(q), D, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(model.gravity(q), G, rtol=0, atol=1e-12 * (1 + np.abs(G).max()))
        np.testing.assert_allclose(
            model.coriolis_matrix(q, qd) @ qd,
            coriolis,
            rtol=0,
            atol=1e-12 * (1 + np.abs(coriolis).max()),
        )
        _, bias = model.link_terms(q, qd)
        np.testing.assert_allclose(
            bias, coriolis + G, rtol=0, atol=1e-12 * (1 + np.abs(bias).max())
        )
        spring = model.K * (theta - q)
        qdd = pin.aba(chain, data, q, qd, spring)
        np.testing.assert_allclose(
            model.link_acceleration(q, qd, theta), qdd, rtol=1e-10, atol=1e-10
        )

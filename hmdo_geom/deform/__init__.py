"""Object deformation under hand contact (paper §4.3): deformation graph, contact targets, energies, solver.

Modules
-------
graph        the embedded-deformation map (Eq. 7) on a template's ``graph.npz``, with its constant
             sparse Jacobian (:class:`~hmdo_geom.deform.graph.EmbeddedDeformation`)
contact      contact targets: penetrating vertices, ray hits on the hand, geodesic diffusion (Eq. 9–11)
anchored     the solver's per-iteration re-detection: contact sources that only grow, targets anchored on
             the rigidly posed template (:class:`~hmdo_geom.deform.anchored.AnchoredContacts`)
energy       the five terms of Eq. 8 as residual blocks with sparse Jacobians; contour correspondences
solver       Levenberg–Marquardt per frame (:class:`~hmdo_geom.deform.solver.FrameDeformer`,
             :func:`~hmdo_geom.deform.solver.deform_frame`)
track        the per-sequence driver (:func:`~hmdo_geom.deform.track.deform_sequence`): meshes, contact
             maps, ``reports/deform.json``, resume
contact_map  the contact-deformation map (npz, coloured PLY, PNG)
cli          ``hmdo object deform``

Example
-------
>>> from hmdo_geom.deform.contact import ContactDiffuser                      # doctest: +SKIP
>>> from hmdo_geom.deform.solver import FrameDeformer
>>> deformer = FrameDeformer(template, graph)          # once per template
>>> diffuser = ContactDiffuser(template)
>>> res = deformer.deform((R, t), hand, cameras=rig, masks=masks, previous=prev, diffuser=diffuser)
>>> res.vertices                                        # (N, 3) world frame, template topology
"""

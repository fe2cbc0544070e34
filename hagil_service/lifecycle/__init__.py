"""Class lifecycle after teaching: update, remove, rename, merge, erase a person, delete a model.

``operations`` does it to one learner (transactional), ``jobs`` runs it as a job on the model's queue
with the forgetting gate and a new version, ``erasure`` removes a person from every version and a
model from the registry, journaled so that a crash resumes instead of leaving data behind.
"""

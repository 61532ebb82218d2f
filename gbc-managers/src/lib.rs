//! Managers and the library of terms (Isaac Lab ManagerBasedRLEnv style): action, observation, reference observation, command, reward, curriculum, physics modifier, termination, event.

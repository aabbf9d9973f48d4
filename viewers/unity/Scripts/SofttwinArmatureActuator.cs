// Actuator: each frame moves every bone a fixed fraction toward the latest target (the paper's free
// interpolation parameter; DTStacks' Lerp toward the newest message, timestamps ignored).
// 1 = snap to each pose; smaller = smoother and later.
using UnityEngine;

namespace Softtwin.Headset
{
    public class SofttwinArmatureActuator : MonoBehaviour
    {
        public SofttwinArmatureProcessor processor;

        [Range(0.01f, 1f)]
        [Tooltip("Fraction of the way to the latest pose per frame")]
        public float interpolation = 0.3f;

        void LateUpdate()
        {
            if (processor == null || !processor.HasTargets) return;
            Transform[] bones = processor.Bones;
            Vector3[] p = processor.TargetPositions;
            Quaternion[] q = processor.TargetRotations;
            float t = Mathf.Clamp01(interpolation);
            for (int i = 0; i < bones.Length; i++)
            {
                Transform bone = bones[i];
                if (bone == null) continue;
                bone.localPosition = Vector3.Lerp(bone.localPosition, p[i], t);
                bone.localRotation = Quaternion.Slerp(bone.localRotation, q[i], t);
            }
        }
    }
}

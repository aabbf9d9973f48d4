// Processor: maps the wire's bone names to the bones of a SkinnedMeshRenderer (the rig's .glb
// imported with glTFast: bone names equal the armature's) and turns each pose into a target in the
// rig's frame. The actuator moves the bones toward the targets.
using UnityEngine;

namespace Softtwin.Headset
{
    public class SofttwinArmatureProcessor : MonoBehaviour
    {
        public SkinnedMeshRenderer skinnedMesh;

        [Tooltip("How the rig got into Unity: glTFast (default), an importer that flips Z, or authored in the protocol's frame")]
        public RigFrame rigFrame = RigFrame.GltfFast;

        /// The bones, in the wire's order (null where the scene's rig has no bone of that name).
        public Transform[] Bones { get; private set; }
        public Vector3[] TargetPositions { get; private set; }
        public Quaternion[] TargetRotations { get; private set; }
        public bool HasTargets { get; private set; }
        public int MissingBones { get; private set; }

        string[] mappedNames;

        /// Null if applied, else why not.
        public string Process(ArmatureMsg msg)
        {
            string problem = EnsureMap(msg.name);
            if (problem != null) return problem;
            for (int i = 0; i < msg.poses.Length; i++)
            {
                BonePose p = PoseMath.ToRigFrame(msg.poses[i], rigFrame);
                TargetPositions[i] = new Vector3(p.px, p.py, p.pz);
                TargetRotations[i] = new Quaternion(p.qx, p.qy, p.qz, p.qw);
            }
            HasTargets = true;
            return null;
        }

        /// The retained rig: check the names against the renderer's bones and start from the rest pose.
        public string SetRig(RigMsg rig)
        {
            string problem = EnsureMap(rig.name);
            if (problem != null) return problem;
            for (int i = 0; i < rig.rest.Length; i++)
            {
                BonePose p = PoseMath.ToRigFrame(rig.rest[i], rigFrame);
                TargetPositions[i] = new Vector3(p.px, p.py, p.pz);
                TargetRotations[i] = new Quaternion(p.qx, p.qy, p.qz, p.qw);
            }
            HasTargets = true;
            return MissingBones == 0 ? null : MissingBones + " rig bones are not in " + skinnedMesh.name;
        }

        string EnsureMap(string[] names)
        {
            if (skinnedMesh == null) return "no SkinnedMeshRenderer assigned";
            if (PoseMath.SameNames(names, mappedNames)) return null;
            Transform[] rendererBones = skinnedMesh.bones;
            var boneNames = new string[rendererBones.Length];
            for (int i = 0; i < rendererBones.Length; i++) boneNames[i] = rendererBones[i] != null ? rendererBones[i].name : null;
            int[] map = PoseMath.MapBones(names, boneNames);
            Bones = new Transform[names.Length];
            MissingBones = 0;
            for (int i = 0; i < names.Length; i++)
            {
                Bones[i] = map[i] >= 0 ? rendererBones[map[i]] : null;
                if (Bones[i] == null) MissingBones++;
            }
            if (MissingBones == names.Length) return "none of the wire's bones is a bone of " + skinnedMesh.name;
            if (MissingBones > 0) Debug.LogWarning("softtwin: " + MissingBones + " bones of the wire are not in " + skinnedMesh.name);
            TargetPositions = new Vector3[names.Length];
            TargetRotations = new Quaternion[names.Length];
            HasTargets = false;
            mappedNames = (string[])names.Clone();
            return null;
        }
    }
}

import * as THREE from 'three';

/**
 * The body around the face: a relaxed arms-down stance instead of the T-pose exporters write,
 * the head bone for framing, and the frame's `pose` (head and eye rotations) on the bones.
 *
 * Bones are found through the VRM humanoid when the model is a VRM (its normalized bones, so
 * three-vrm carries the pose to the raw bones and spring bones see it), else by the names
 * Mixamo, Ready Player Me, VRoid, Character Creator and Blender's Rigify/metarig use. A head with
 * no skeleton at all (the default face) turns as a whole about where the spine would meet it,
 * found from its shape as `morph_gpu` finds it (a fifth of a head above the lowest vertex that
 * any target moves, behind the middle of the face).
 */
export class Posture {

	/**
	 * Bone name patterns for models without a VRM humanoid, tried in order against the name with
	 * any `prefix:` (Mixamo `mixamorig:`) cut off, case-insensitively.
	 */
	static NAMES = {
		head: [ /^head$/, /^j_bip_c_head$/, /^cc_base_head$/, /^bip\d*[ _]head$/, /^def[-_]head$/ ],
		neck: [ /^neck$/, /^j_bip_c_neck$/, /^cc_base_necktwist01$/, /^neck_?01$/, /^bip\d*[ _]neck$/, /^def[-_]neck$/ ],
		leftEye: [ /^lefteye$/, /^eye[._]?l$/, /^j_adj_l_faceeye$/, /^cc_base_l_eye$/ ],
		rightEye: [ /^righteye$/, /^eye[._]?r$/, /^j_adj_r_faceeye$/, /^cc_base_r_eye$/ ],
		leftUpperArm: [ /^leftarm$/, /^upperarm[._]?l$/, /^j_bip_l_upperarm$/, /^cc_base_l_upperarm$/, /^upper_arm[._]l$/, /^l_?upperarm$/, /^bip\d*[ _]l[ _]upperarm$/ ],
		rightUpperArm: [ /^rightarm$/, /^upperarm[._]?r$/, /^j_bip_r_upperarm$/, /^cc_base_r_upperarm$/, /^upper_arm[._]r$/, /^r_?upperarm$/, /^bip\d*[ _]r[ _]upperarm$/ ],
		leftLowerArm: [ /^leftforearm$/, /^lowerarm[._]?l$/, /^j_bip_l_lowerarm$/, /^cc_base_l_forearm$/, /^forearm[._]l$/, /^l_?forearm$/, /^bip\d*[ _]l[ _]forearm$/ ],
		rightLowerArm: [ /^rightforearm$/, /^lowerarm[._]?r$/, /^j_bip_r_lowerarm$/, /^cc_base_r_forearm$/, /^forearm[._]r$/, /^r_?forearm$/, /^bip\d*[ _]r[ _]forearm$/ ],
	};

	/** How far the relaxed arms hang out from straight down, radians. */
	static ARM_SPREAD = THREE.MathUtils.degToRad( 14 );

	/**
	 * @param {import('three').Object3D} root the model.
	 * @param {object|null} vrm the three-vrm VRM, when the model is one.
	 */
	constructor( root, vrm = null ) {

		this.root = root;
		this.vrm = vrm;
		root.updateWorldMatrix( true, true );
		/** @type {Object<string, import('three').Object3D|null>} */
		this.bones = {};
		for ( const role of Object.keys( Posture.NAMES ) ) this.bones[ role ] = this.find( role );
		/** @type {Map<import('three').Object3D, import('three').Quaternion>} rest rotations. */
		this.rest = new Map();
		for ( const bone of Object.values( this.bones ) ) if ( bone ) this.rest.set( bone, bone.quaternion.clone() );
		/** @type {boolean} the arms were lowered from a T- or A-pose. */
		this.relaxed = false;
		/** @type {import('three').Vector3|null} for a head without bones: its pivot, model frame. */
		this.pivot = ! vrm && ! this.bones.head && ! this.bones.neck ? headPivot( root ) : null;
		this.restPosition = root.position.clone();
		this.restQuaternion = root.quaternion.clone();

	}

	/**
	 * @private
	 * @param {string} role a VRM humanoid bone name.
	 * @returns {import('three').Object3D|null}
	 */
	find( role ) {

		if ( this.vrm?.humanoid ) return this.vrm.humanoid.getNormalizedBoneNode( role ) ?? null;
		const patterns = Posture.NAMES[ role ];
		let found = null;
		let rank = Infinity;
		this.root.traverse( ( object ) => {

			if ( ! object.isBone && object.type !== 'Object3D' && ! object.isObject3D ) return;
			if ( object.isMesh ) return;
			const name = object.name.replace( /^.*:/, '' ).toLowerCase();
			const index = patterns.findIndex( ( pattern ) => pattern.test( name ) );
			if ( index >= 0 && index < rank ) {

				found = object;
				rank = index;

			}

		} );
		return found;

	}

	/** @returns {import('three').Object3D|null} the head bone (raw, for framing). */
	get headBone() {

		return this.vrm?.humanoid?.getRawBoneNode( 'head' ) ?? this.bones.head;

	}

	/**
	 * Lowers arms that stand out sideways (a T-pose, or an A-pose less than 45° down) to hang
	 * at {@link Posture.ARM_SPREAD} from the body, turning each upper arm in world space so the
	 * result does not depend on the rig's bone axes.
	 *
	 * @returns {boolean} whether any arm moved.
	 */
	relaxArms() {

		let moved = false;
		for ( const side of [ 'left', 'right' ] ) {

			const upper = this.bones[ `${ side }UpperArm` ];
			const lower = this.bones[ `${ side }LowerArm` ];
			if ( ! upper || ! lower || ! upper.parent ) continue;
			this.root.updateWorldMatrix( true, true );
			const shoulder = upper.getWorldPosition( new THREE.Vector3() );
			const elbow = lower.getWorldPosition( new THREE.Vector3() );
			const along = elbow.sub( shoulder );
			if ( along.lengthSq() < 1e-12 ) continue;
			along.normalize();
			// Below 45° already: the model is posed; leave it.
			if ( along.y < - Math.SQRT1_2 ) continue;
			const out = Math.sign( along.x ) || ( side === 'left' ? 1 : - 1 );
			const down = new THREE.Vector3( out * Math.sin( Posture.ARM_SPREAD ), - Math.cos( Posture.ARM_SPREAD ), 0 );
			rotateInWorld( upper, new THREE.Quaternion().setFromUnitVectors( along, down ) );
			moved = true;

		}

		this.root.updateWorldMatrix( true, true );
		this.relaxed = this.relaxed || moved;
		return moved;

	}

	/**
	 * Applies a frame's `pose`: the head rotation shared between neck (40 %) and head (60 %),
	 * the eyes through the VRM's look-at (yaw/pitch in degrees) or the eye bones.
	 *
	 * @param {ArrayLike<number>|null} head unit quaternion `[x, y, z, w]`, glTF frame (+Y up, +Z
	 *   out of the face), relative to the rest pose; `null` leaves the head alone.
	 * @param {ArrayLike<number>|null} eyes the same for the gaze.
	 */
	applyPose( head, eyes ) {

		if ( head ) {

			const q = new THREE.Quaternion( head[ 0 ], head[ 1 ], head[ 2 ], head[ 3 ] ).normalize();
			const identity = new THREE.Quaternion();
			const { neck, head: headBone } = this.bones;
			if ( neck && headBone ) {

				this.setRelative( neck, identity.clone().slerp( q, 0.4 ) );
				this.setRelative( headBone, identity.clone().slerp( q, 0.6 ) );

			} else if ( headBone ) {

				this.setRelative( headBone, q );

			} else if ( this.pivot ) {

				// The whole model turns by q (model frame) about the pivot, which stays put.
				const p = this.pivot;
				this.root.quaternion.copy( this.restQuaternion ).multiply( q );
				const shift = p.clone().sub( p.clone().applyQuaternion( q ) ).multiply( this.root.scale );
				this.root.position.copy( this.restPosition ).add( shift.applyQuaternion( this.restQuaternion ) );

			}

		}

		if ( eyes ) {

			const q = new THREE.Quaternion( eyes[ 0 ], eyes[ 1 ], eyes[ 2 ], eyes[ 3 ] ).normalize();
			if ( this.vrm?.lookAt ) {

				const dir = new THREE.Vector3( 0, 0, 1 ).applyQuaternion( q );
				this.vrm.lookAt.autoUpdate = false;
				this.vrm.lookAt.yaw = THREE.MathUtils.radToDeg( Math.atan2( dir.x, dir.z ) );
				this.vrm.lookAt.pitch = - THREE.MathUtils.radToDeg( Math.atan2( dir.y, Math.hypot( dir.x, dir.z ) ) );

			} else {

				for ( const bone of [ this.bones.leftEye, this.bones.rightEye ] ) if ( bone ) this.setRelative( bone, q );

			}

		}

	}

	/**
	 * Sets a bone to its rest rotation turned by `q`, `q` given in the model's frame (for VRM
	 * normalized bones that is the bone's own frame; for raw bones it is converted).
	 *
	 * @private
	 * @param {import('three').Object3D} bone
	 * @param {import('three').Quaternion} q
	 */
	setRelative( bone, q ) {

		const rest = this.rest.get( bone ) ?? new THREE.Quaternion();
		if ( this.vrm?.humanoid ) {

			bone.quaternion.copy( q ).multiply( rest );
			return;

		}

		// The bone's parent frame relative to the model root (rest pose): P. A turn q in the
		// model's frame, seen from the parent frame, is P⁻¹ q P.
		const parentWorld = new THREE.Quaternion();
		bone.parent.getWorldQuaternion( parentWorld );
		const rootWorld = this.root.getWorldQuaternion( new THREE.Quaternion() );
		const p = rootWorld.invert().multiply( parentWorld );
		const local = p.clone().invert().multiply( q ).multiply( p );
		bone.quaternion.copy( local ).multiply( rest );

	}

}

/**
 * Turns an object by a world-space rotation, keeping its position.
 *
 * @param {import('three').Object3D} object
 * @param {import('three').Quaternion} turn
 */
function rotateInWorld( object, turn ) {

	const parentWorld = object.parent.getWorldQuaternion( new THREE.Quaternion() );
	const world = object.getWorldQuaternion( new THREE.Quaternion() );
	const next = turn.clone().multiply( world );
	object.quaternion.copy( parentWorld.invert().multiply( next ) );
	object.updateWorldMatrix( false, true );

}

/**
 * The head-turn pivot of a model without bones, in its own frame, or null when nothing in it
 * morphs or it is skinned (a skinned body turned as a whole would be wrong).
 *
 * @param {import('three').Object3D} root
 * @returns {import('three').Vector3|null}
 */
function headPivot( root ) {

	let skinned = false;
	const moving = new THREE.Box3();
	let top = - Infinity;
	root.updateWorldMatrix( true, true );
	const toRoot = root.matrixWorld.clone().invert();
	const v = new THREE.Vector3();
	root.traverse( ( object ) => {

		if ( object.isSkinnedMesh ) skinned = true;
		if ( ! object.isMesh ) return;
		const geometry = object.geometry;
		const position = geometry.attributes.position;
		const toModel = toRoot.clone().multiply( object.matrixWorld );
		const targets = geometry.morphAttributes.position ?? [];
		const relative = geometry.morphTargetsRelative;
		for ( let i = 0; i < position.count; i ++ ) {

			v.fromBufferAttribute( position, i ).applyMatrix4( toModel );
			top = Math.max( top, v.y );
			for ( const target of targets ) {

				const dx = target.getX( i ) - ( relative ? 0 : position.getX( i ) );
				const dy = target.getY( i ) - ( relative ? 0 : position.getY( i ) );
				const dz = target.getZ( i ) - ( relative ? 0 : position.getZ( i ) );
				if ( Math.abs( dx ) > 2e-4 || Math.abs( dy ) > 2e-4 || Math.abs( dz ) > 2e-4 ) {

					moving.expandByPoint( v );
					break;

				}

			}

		}

	} );
	if ( skinned || moving.isEmpty() ) return null;
	const chin = moving.min.y;
	const head = Math.max( top - chin, 1e-6 );
	return new THREE.Vector3(
		0.5 * ( moving.min.x + moving.max.x ),
		chin + 0.2 * head,
		moving.min.z + 0.35 * ( moving.max.z - moving.min.z ),
	);

}
